"""``manifolds demo``: the whole system on one machine, end to end, and its report.

* :mod:`services.demo.config` — what a run does (full or ``--quick``);
* :mod:`services.demo.progress` — the text progress bars and the stage timings;
* :mod:`services.demo.system` — the demo's own router, store and services (child processes);
* :mod:`services.demo.pipeline` — the stages: services, record, train, baseline, playback,
  turn, figures, shutdown, report (open-loop playback: :mod:`services.demo.playback`);
* :mod:`services.demo.fig5` — the paper's Fig. 5 and the MP4 from the controller's telemetry;
* :mod:`services.demo.charts` — matplotlib charts of the results;
* :mod:`services.demo.report` — ``README.md`` and ``index.html``.
"""
