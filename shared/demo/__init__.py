"""``manifolds demo``: the whole system on one machine, end to end, and its report.

* :mod:`shared.demo.config` — what a run does (full or ``--quick``);
* :mod:`shared.demo.progress` — the text progress bars and the stage timings;
* :mod:`shared.demo.system` — the demo's own router, store and services (child processes);
* :mod:`shared.demo.pipeline` — the stages: services, record, train, baseline, playback,
  turn, figures, shutdown, report (open-loop playback: :mod:`shared.playback`);
* :mod:`shared.demo.fig5` — the paper's Fig. 5 and the MP4 from the controller's telemetry;
* :mod:`shared.demo.charts` — matplotlib charts of the results;
* :mod:`shared.demo.report` — ``README.md`` and ``index.html``.
"""
