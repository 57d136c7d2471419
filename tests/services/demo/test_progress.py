"""The demo's progress: a stage run beside the current one prints lines, not a bar, and
its timing says it ran beside, from when."""

from __future__ import annotations

import io
import threading

from services.demo.progress import Progress


def test_a_background_stage_beside_a_foreground_one() -> None:
    out = io.StringIO()
    p = Progress(["services", "turn", "trials"], stream=out, min_interval_s=60.0)
    with p.stage("services") as s:
        s.update(1, 1, "up")
    started, release = threading.Event(), threading.Event()

    def beside() -> None:
        with p.background("trials") as b:
            b.update(0, 2, "first trial")
            started.set()
            release.wait(5.0)
            b.update(1, 2, "second trial")
            b.note = "2 trials"

    thread = threading.Thread(target=beside)
    thread.start()
    assert started.wait(5.0)
    with p.stage("turn") as s:
        s.update(0, 1, "a turn")
        release.set()
        thread.join(5.0)
        assert p.current is s  # the background stage never took the bar
        s.note = "1 turn"
    p.close()

    text = out.getvalue()
    assert "[3/3] trials" in text and "first trial" in text and "second trial" in text
    by = {t.stage: t for t in p.timings}
    assert set(by) == {"services", "turn", "trials"}
    assert by["trials"].background and not by["turn"].background
    assert by["trials"].note == "2 trials" and by["turn"].note == "1 turn"
    assert by["services"].start_s <= by["trials"].start_s <= by["turn"].start_s
    assert all(t.ok and t.seconds >= 0 for t in p.timings)


def test_a_failing_background_stage_is_timed_as_failed() -> None:
    p = Progress(["door"], stream=io.StringIO())
    try:
        with p.background("door"):
            raise RuntimeError("door physics died")
    except RuntimeError:
        pass
    p.close()
    (t,) = p.timings
    assert not t.ok and t.background and "door physics died" in t.note
