"""Engine creation (SQLite pragmas) and Alembic migrations run from code."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url

log = logging.getLogger("mm.store.db")

MIGRATIONS = Path(__file__).resolve().parent / "migrations"


def create_db_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite files get WAL, foreign keys and a busy timeout."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database or ""
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=10)


def sqlite_path(engine: Engine) -> Path | None:
    """The SQLite file of ``engine`` (None for another backend or an in-memory database)."""
    if engine.dialect.name != "sqlite":
        return None
    database = engine.url.database or ""
    if not database or database == ":memory:" or database.startswith("file:"):
        return None
    return Path(database).resolve()


def database_identity(engine: Engine) -> tuple:
    """What says this is still the database the store opened.

    SQLite: the file's (device, inode), so a deleted or replaced file is noticed (SQLite
    itself would go on writing to the unlinked inode). PostgreSQL: the database's name and
    OID, from a query (a dropped and re-created database has a new OID).
    """
    path = sqlite_path(engine)
    if path is not None:
        st = os.stat(path)  # FileNotFoundError when the file is gone
        return ("sqlite", st.st_dev, st.st_ino)
    with engine.connect() as conn:
        if engine.dialect.name == "postgresql":
            row = conn.execute(
                text(
                    "select current_database(), oid from pg_database "
                    "where datname = current_database()"
                )
            ).one()
            return ("postgresql", str(row[0]), int(row[1]))
        conn.execute(text("select 1"))
    return (engine.dialect.name,)


def _sqlite_pragmas(dbapi_connection, _record) -> None:  # noqa: ANN001 - DBAPI objects
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA synchronous=FULL")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


def alembic_config() -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Bring the schema to ``revision`` (idempotent)."""
    cfg = alembic_config()
    with engine.begin() as connection:
        cfg.attributes["connection"] = connection
        command.upgrade(cfg, revision)
