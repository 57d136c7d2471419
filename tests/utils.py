"""Test helpers: free ports and child processes that are always cleaned up."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process whose combined output is collected; ``stop()`` never leaves it running.

    Usage::

        with Proc([sys.executable, "-m", "services.physics"], env=...) as p:
            p.wait_for_line("ready")
    """

    def __init__(self, argv: Sequence[str], env: dict[str, str] | None = None, name: str = ""):
        self.argv = list(argv)
        self.name = name or " ".join(self.argv[-2:])
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc: subprocess.Popen | None = None

    def start(self) -> Proc:
        self.proc = subprocess.Popen(
            self.argv,
            env=self.env,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
        )
        self._pump_thread = threading.Thread(target=self._pump, daemon=True)
        self._pump_thread.start()
        return self

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def mark(self) -> int:
        """The number of lines so far: ``wait_for_line(..., since=mark)`` looks only after it."""
        with self._cond:
            return len(self.lines)

    def wait_for_line(self, needle: str, timeout: float = 30.0, since: int = 0) -> str:
        """Block until a line containing ``needle`` appears (after line ``since``);
        AssertionError with the log if it does not within ``timeout``."""
        deadline = time.monotonic() + timeout
        seen = since
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if needle in line:
                        return line
                seen = len(self.lines)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self.proc is not None and self.proc.poll() is not None):
                    break
                self._cond.wait(min(remaining, 0.1))
        raise AssertionError(
            f"{self.name}: no line containing {needle!r} within {timeout} s "
            f"(exit code {self.proc.poll() if self.proc else None}); output:\n{self.output[-4000:]}"
        )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._pump_thread.join(timeout=5)
        if self.proc.stdout is not None and not self.proc.stdout.closed:
            self.proc.stdout.close()
        return self.proc.returncode

    def __enter__(self) -> Proc:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def service_env(endpoint: str, **extra: str) -> dict[str, str]:
    """This process's environment without any MM_* setting, connected to ``endpoint``,
    plus ``extra``: what a service started by a test sees."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    return {**env, "MM_BUS_CONNECT": endpoint, **extra}


def python_module(module: str, *args: str, env: dict[str, str] | None = None) -> Proc:
    return Proc([sys.executable, "-m", module, *args], env=env, name=module)
