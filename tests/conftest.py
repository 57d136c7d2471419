"""Fixtures shared by every test package.

* every test starts with no ``MM_*`` variables from the caller's environment;
* ``router_endpoint``: one real Zenoh router process (the project's own,
  ``python -m services.cli.router``) on a free loopback port for the session;
* ``router``: that endpoint, with ``MM_ROUTER_LISTEN`` / ``MM_BUS_CONNECT`` set
  so that sessions and child processes started by the test use it;
* under ``PYTHONDONTWRITEBYTECODE`` the suite's service and CLI processes (a few hundred)
  and this one share a bytecode cache in the temp folder instead of each compiling
  every module anew (``shared.util.share_bytecode_cache``, as ``manifolds demo`` does).
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

import shared  # noqa: F401 - the headless GL default before a test imports mujoco
from shared.util import share_bytecode_cache
from tests.utils import free_port, python_module

_PYCACHE = Path(tempfile.gettempdir()) / f"manifolds-tests-pycache-{os.getuid()}"
if share_bytecode_cache(os.environ, _PYCACHE):
    sys.pycache_prefix, sys.dont_write_bytecode = str(_PYCACHE), False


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
    with python_module("services.cli.router", env=env) as router:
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


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    # Small problems: one BLAS thread is faster on a busy machine (and deterministic).
    from shared.ukr import limit_blas_threads

    with limit_blas_threads(1):
        yield


# --- datasets and manifolds shared by several test packages ------------------------------
@pytest.fixture(scope="session")
def synthetic_dataset():
    """Five radii x 3 sequences of the seeded synthetic family (shared.synthetic)."""
    from shared.synthetic import make_dataset

    return make_dataset(sequences_per_radius=3, seed=5, n_range=(30, 40))


@pytest.fixture(scope="session")
def small_dataset():
    """Four radii x 2 short synthetic sequences: quick to train on."""
    from shared.synthetic import make_dataset

    return make_dataset((1.5, 2.0, 2.5, 3.0), sequences_per_radius=2, seed=3, n_range=(30, 36))


@pytest.fixture(scope="session")
def built(small_dataset):
    """Both constructions of ``small_dataset``."""
    from shared.construction import build
    from shared.messages.trainer import METHODS

    return {m: build(small_dataset, m) for m in METHODS}


@pytest.fixture
def dataset_file(tmp_path, small_dataset):
    return small_dataset.save(tmp_path / "small.npz")


@pytest.fixture(scope="session")
def default_dataset():
    """The project's default dataset (the datasource's defaults: 5 sequences for each of
    the default radii, seed 0), recorded with the scripted demonstrator through the
    physics logic in this process (lockstep: the same bytes as through the bus). Recorded
    once per test session; the controller's tests and the UKR's grid search share it."""
    from services.datasource.local import LocalPhysics
    from services.datasource.recorder import record_dataset
    from shared.messages.demos import RecordRequest

    defaults = RecordRequest()
    dataset, _ = record_dataset(
        LocalPhysics(), defaults.radii_cm, defaults.sequences, defaults.seed
    )
    return dataset


@pytest.fixture(scope="session")
def structured_manifold(default_dataset):
    """The structured manifold of ``default_dataset``."""
    from shared.construction import build

    return build(default_dataset, "structured").manifold
