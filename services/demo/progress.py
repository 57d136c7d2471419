"""Text progress for the demo: one bar per stage, what runs, elapsed time; stage timings.

No dependency: on a terminal the bar is redrawn in place (``\\r``) a few times a
second, elsewhere (CI logs, tests) a line is printed when the message changes,
at most every ``min_interval_s`` otherwise, and at the end of every stage.

A stage run beside the others (:meth:`Progress.background`) has no bar: what it does
is printed as a line when it changes, and its timing says when it started.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from typing import TextIO

WIDTH = 24


@dataclass
class Timing:
    stage: str
    seconds: float
    note: str = ""
    ok: bool = True
    start_s: float = 0.0  # since the run started
    background: bool = False  # ran beside the other stages


class Stage:
    def __init__(self, progress: Progress, index: int, name: str, background: bool = False) -> None:
        self.progress = progress
        self.background = background
        self.index = index
        self.name = name
        self.t0 = time.monotonic()
        self.done = 0.0
        self.total = 1.0
        self.message = ""
        self.note = ""
        self.printed = ""  # a background stage's last printed message

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def update(self, done: float, total: float | None = None, message: str | None = None) -> None:
        with self.progress.lock:
            self.done = float(done)
            if total is not None:
                self.total = max(float(total), 1e-9)
            if message is not None:
                self.message = message
        self.progress.draw(self)

    def log(self, text: str) -> None:
        """A permanent line above the bar (what was decided, where things are)."""
        self.progress.line(f"      {text}")

    def line(self, final: bool = False) -> str:
        frac = min(max(self.done / self.total, 0.0), 1.0)
        filled = int(round(WIDTH * frac))
        bar = "#" * filled + "-" * (WIDTH - filled)
        n = self.progress.n_stages
        head = f"[{self.index}/{n}] {self.name:<9} [{bar}] {frac:4.0%} {self.elapsed:6.1f}s"
        total = f"(total {self.progress.elapsed:5.1f}s)"
        tail = self.note if final else self.message
        return f"{head} {total} {tail}".rstrip()


class Progress:
    def __init__(
        self, stages: list[str], stream: TextIO | None = None, min_interval_s: float = 5.0
    ) -> None:
        self.stages = list(stages)
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval_s = min_interval_s
        self.t0 = time.monotonic()
        self.lock = threading.RLock()
        self.timings: list[Timing] = []
        self.current: Stage | None = None
        self._last_print = 0.0
        self._last_msg = ""
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, daemon=True, name="demo-progress")
        self._ticker.start()

    @property
    def n_stages(self) -> int:
        return len(self.stages)

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def _tick(self) -> None:
        while not self._stop.wait(0.5 if self.tty else self.min_interval_s):
            stage = self.current
            if stage is not None:
                self.draw(stage, tick=True)

    def _write(self, text: str) -> None:
        with self.lock:
            self.stream.write(text)
            self.stream.flush()

    def line(self, text: str) -> None:
        with self.lock:
            if self.tty:
                self._write("\r\x1b[2K" + text + "\n")
                if self.current is not None:
                    self._write(self.current.line()[:200])
            else:
                self._write(text + "\n")

    def draw(self, stage: Stage, tick: bool = False) -> None:
        with self.lock:
            if stage.background:
                if stage.message != stage.printed:
                    stage.printed = stage.message
                    self.line(stage.line())
                return
            if stage is not self.current:
                return
            text = stage.line()
            if self.tty:
                self._write("\r\x1b[2K" + text[:200])
                return
            now = time.monotonic()
            changed = stage.message != self._last_msg
            if changed or now - self._last_print >= self.min_interval_s:
                if tick and not changed and now - self._last_print < self.min_interval_s:
                    return
                self._write(text + "\n")
                self._last_print = now
                self._last_msg = stage.message

    def stage(self, name: str) -> _StageContext:
        return _StageContext(self, name)

    def background(self, name: str) -> _StageContext:
        """A stage that runs in another thread beside the current ones (no bar)."""
        return _StageContext(self, name, background=True)

    def close(self) -> None:
        self._stop.set()


class _StageContext:
    def __init__(self, progress: Progress, name: str, background: bool = False) -> None:
        self.progress = progress
        self.name = name
        self.background = background

    def __enter__(self) -> Stage:
        p = self.progress
        index = p.stages.index(self.name) + 1 if self.name in p.stages else len(p.timings) + 1
        stage = Stage(p, index, self.name, self.background)
        if not self.background:
            with p.lock:
                p.current = stage
                p._last_msg = ""
        stage.update(0, 1, "starting")
        self.stage = stage
        return stage

    def __exit__(self, exc_type, exc, tb) -> None:
        p = self.progress
        s = self.stage
        ok = exc_type is None
        if ok:
            s.done = s.total
            s.note = s.note or "done"
        else:
            s.note = f"FAILED: {exc}" if exc is not None else "FAILED"
        with p.lock:
            final = s.line(final=True)
            if s.background:
                p.line(final)
            else:
                p.current = None
                p._write(("\r\x1b[2K" if p.tty else "") + final + "\n")
            start = s.t0 - p.t0
            p.timings.append(Timing(s.name, s.elapsed, s.note, ok, start, s.background))
