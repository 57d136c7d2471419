"""``manifolds store backup FILE`` / ``manifolds store restore FILE`` (docs/operations.md).

Both work on the store's database directly (``MM_STORE_DATABASE_URL``, default the
SQLite file in ``MM_STORE_DATA_DIR``; or ``--database-url``), SQLite or PostgreSQL, and
either way round. A backup can run while the store serves; a restore needs an empty
database (stop the store, or point it at the new database afterwards).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "back up the store's database to one file, or restore it from one"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    for action, what in (
        ("backup", "write every manifold, version and array to FILE (a zip archive)"),
        ("restore", "restore FILE into an empty database (migrated first)"),
    ):
        p = sub.add_parser(action, help=what, description=what)
        p.add_argument("file", type=Path, metavar="FILE")
        p.add_argument(
            "--database-url",
            help="SQLAlchemy URL (default MM_STORE_DATABASE_URL, or the SQLite file in "
            "MM_STORE_DATA_DIR)",
        )


def run(args: argparse.Namespace) -> int:
    from services.store import backup
    from services.store.db import create_db_engine
    from services.store.settings import StoreSettings
    from shared.errors import InputError
    from shared.settings import load

    overrides = {"database_url": args.database_url} if args.database_url else {}
    settings = load(StoreSettings, **overrides)
    engine = create_db_engine(str(settings.database_url))
    where = engine.url.render_as_string(hide_password=True)
    try:
        if args.action == "backup":
            summary = backup.backup(engine, args.file)
            print(f"backed up {summary} from {where} to {args.file}")
        else:
            summary = backup.restore(engine, args.file)
            print(f"restored {summary} from {args.file} into {where}")
    except (backup.BackupError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - a database that does not answer: one line
        print(f"error: {args.action} with {where} failed: {type(exc).__name__}: {exc}",
              file=sys.stderr)  # fmt: skip
        return 1
    finally:
        engine.dispose()
    return 0
