"""Test helpers for the store: a synthetic manifold and a live uvicorn server in a thread."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np

from services.store.app import create_app
from services.store.server import StoreServer
from services.store.settings import StoreSettings
from shared.hand_model import JOINT_RANGES, N_JOINTS

RADII = (1.5, 2.0, 2.5, 3.0, 3.5)
TOKEN = "test-token"


def synthetic_data(
    steps: int = 16, radii: tuple[float, ...] = RADII, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (n, 2) = (time in [0, 1), radius cm), Y (n, 24) postures in range, sequence ids)."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) / steps
    X = np.array([[ti, r] for r in radii for ti in t], dtype=np.float64)
    seq = np.repeat(np.arange(len(radii)), steps)
    lo, hi = JOINT_RANGES[:, 0], JOINT_RANGES[:, 1]
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    phase = rng.uniform(0, 2 * np.pi, N_JOINTS)
    ang = 2 * np.pi * X[:, :1]
    radius = (X[:, 1:2] - 2.5) / 2.0
    Y = mid + 0.5 * half * np.sin(ang + phase) + 0.3 * half * radius
    return X, Y, seq


def make_model(
    steps: int = 16, radii: tuple[float, ...] = RADII, seed: int = 0, periodic: bool = False
) -> Any:
    """A fitted 2-D UKR of the synthetic data (latent positions kept at their init)."""
    from shared.ukr import UKR

    X, Y, seq = synthetic_data(steps, radii, seed)
    ukr = UKR(n_components=2, init="given", max_iter=0, periodic={0: 1.0} if periodic else None)
    return ukr.fit(Y, X0=X, sequence_ids=seq)


def make_document(**kw: Any) -> dict[str, Any]:
    return make_model(**kw).to_dict()


def upload_body(name: str, document: dict[str, Any], **kw: Any) -> dict[str, Any]:
    return {
        "name": name,
        "task": kw.pop("task", "cap-turning"),
        "method": kw.pop("method", "paper"),
        "model": document,
        "metrics": kw.pop("metrics", {"reconstruction_error": 0.01}),
        **kw,
    }


@dataclass
class LiveStore:
    url: str
    settings: StoreSettings
    app: Any
    server: StoreServer

    def client(self, token: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60)


@contextmanager
def live_store(settings: StoreSettings, bus: Any | None = None) -> Iterator[LiveStore]:
    """The real app behind uvicorn on a free loopback port, in a thread."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    settings = settings.model_copy(update={"host": "127.0.0.1", "port": port})
    app = create_app(settings, bus=bus)
    server = StoreServer(app, settings, log_level="warning")
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the store did not start")
        time.sleep(0.02)
    try:
        yield LiveStore(url=f"http://127.0.0.1:{port}", settings=settings, app=app, server=server)
    finally:
        server.should_exit = True
        thread.join(timeout=15)
        sock.close()
