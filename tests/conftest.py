"""Fixtures shared by every test package.

* every test starts with no ``MM_*`` variables from the caller's environment;
* ``router_endpoint``: one real Zenoh router process (the project's own,
  ``python -m shared.commands.router``) on a free loopback port for the session;
* ``router``: that endpoint, with ``MM_ROUTER_LISTEN`` / ``MM_BUS_CONNECT`` set
  so that sessions and child processes started by the test use it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from tests.utils import free_port, python_module


@pytest.fixture(autouse=True)
def _clean_mm_environ(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.startswith("MM_"):
            monkeypatch.delenv(name)


@pytest.fixture(scope="session")
def router_endpoint() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env["MM_ROUTER_LISTEN"] = endpoint
    with python_module("shared.commands.router", env=env) as router:
        router.wait_for_line("router ready", timeout=20)
        yield endpoint
        assert router.alive(), f"the test router died:\n{router.output[-2000:]}"


@pytest.fixture
def router(router_endpoint: str, monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("MM_ROUTER_LISTEN", router_endpoint)
    monkeypatch.setenv("MM_BUS_CONNECT", router_endpoint)
    return router_endpoint


@pytest.fixture
def bus_session(router: str) -> Iterator[object]:
    """A plain client session on the test router (closed after the test)."""
    from shared.bus import open_session

    with open_session() as session:
        yield session
