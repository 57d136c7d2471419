"""Store fixtures: a database per backend (SQLite file; PostgreSQL when reachable) and live servers.

PostgreSQL: ``MM_TEST_POSTGRES_URL`` (default the local server's ``test``
database); each run creates its own schema and drops it at the end. When the
server is not reachable the PostgreSQL variants are skipped with the reason.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from services.store.settings import StoreSettings
from tests.services.store.helpers import TOKEN, LiveStore, live_store

POSTGRES_URL = os.environ.get(
    "MM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)

BACKENDS = ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]


def _postgres_problem() -> str | None:
    try:
        engine = create_engine(POSTGRES_URL, connect_args={"connect_timeout": 3})
        with engine.connect() as conn:
            conn.execute(text("select 1"))
        engine.dispose()
    except Exception as exc:  # noqa: BLE001 - any failure means "not reachable"
        return f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
    return None


@contextmanager
def postgres_schema(prefix: str) -> Iterator[str]:
    """A URL whose search_path is a fresh schema ``<prefix>_<random>`` of the test database,
    dropped on the way out."""
    schema = f"{prefix}_{uuid.uuid4().hex[:10]}"
    admin = create_engine(POSTGRES_URL)
    with admin.begin() as conn:
        conn.execute(text(f'create schema "{schema}"'))
    url = make_url(POSTGRES_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.begin() as conn:
            conn.execute(text(f'drop schema if exists "{schema}" cascade'))
        admin.dispose()


@pytest.fixture(scope="session")
def postgres_schema_url() -> Iterator[str]:
    """The run's schema of the test database (skips when PostgreSQL is not reachable)."""
    problem = _postgres_problem()
    if problem:
        pytest.skip(f"PostgreSQL not reachable at MM_TEST_POSTGRES_URL={POSTGRES_URL}: {problem}")
    with postgres_schema("mm_store_test") as url:
        yield url


def database_url(backend: str, tmp: Path, request: pytest.FixtureRequest) -> str:
    if backend == "sqlite":
        return f"sqlite:///{tmp / 'store.sqlite3'}"
    return request.getfixturevalue("postgres_schema_url")


@pytest.fixture(scope="module", params=BACKENDS)
def backend_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> str:
    """One database per test module and backend."""
    if request.param == "postgres":
        # Modules share the run's schema: start each one from empty tables.
        url = request.getfixturevalue("postgres_schema_url")
        engine = create_engine(url)
        with engine.begin() as conn:
            exists = conn.execute(text("select to_regclass('manifolds')")).scalar()
            if exists:
                conn.execute(text("truncate manifolds, manifold_versions, version_arrays"))
        engine.dispose()
        return url
    return f"sqlite:///{tmp_path_factory.mktemp('store') / 'store.sqlite3'}"


@pytest.fixture(scope="module")
def store(backend_url: str) -> Iterator[LiveStore]:
    """A live store (real HTTP through uvicorn) with a write token and the bus off."""
    settings = StoreSettings(database_url=backend_url, token=TOKEN, bus=False)
    with live_store(settings) as live:
        yield live
