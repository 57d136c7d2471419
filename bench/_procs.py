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


@contextmanager
def service(module: str, env: dict[str, str], ready: str) -> Iterator[subprocess.Popen]:
    """``python -m module`` until it prints a line containing ``ready``; SIGTERM on exit."""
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
        # keep reading: a child whose log fills the pipe would block in its next write
        threading.Thread(target=_drain, args=(p.stdout,), daemon=True).start()
        yield p
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        if p.stdout:
            p.stdout.close()
