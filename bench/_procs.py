"""Child processes for the benchmarks: free ports and services that are always stopped."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _drain(stream) -> None:
    try:
        for _ in stream:
            pass
    except (OSError, ValueError):  # closed when the service is stopped
        pass


def start(module: str, env: dict[str, str], ready: str) -> subprocess.Popen:
    """``python -m module``, once it has printed a line containing ``ready`` (its output
    is drained from then on); :func:`stop` it, or use :func:`service`."""
    p = subprocess.Popen(
        [sys.executable, "-m", module],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        cwd=REPO,
    )
    try:
        deadline = time.monotonic() + 60
        for line in p.stdout:  # type: ignore[union-attr]
            if ready in line:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{module} did not start")
        else:
            raise RuntimeError(f"{module} exited: rc {p.wait()}")
    except BaseException:
        stop(p)
        raise
    # keep reading: a child whose log fills the pipe would block in its next write
    threading.Thread(target=_drain, args=(p.stdout,), daemon=True).start()
    return p


def stop(p: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    """Send ``sig`` (SIGKILL after 10 s) and reap it."""
    p.send_signal(sig)
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    if p.stdout:
        p.stdout.close()


@contextmanager
def service(module: str, env: dict[str, str], ready: str) -> Iterator[subprocess.Popen]:
    """``python -m module`` until it prints a line containing ``ready``; SIGTERM on exit."""
    p = start(module, env, ready)
    try:
        yield p
    finally:
        stop(p)
