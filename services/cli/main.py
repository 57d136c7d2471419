"""``manifolds``: the one command-line entry point.

Each sub-command lives in its own module exposing ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only
when their command runs, so ``manifolds --help`` stays fast and a command whose
service is not installed is simply absent.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from shared.settings import SettingsError
from shared.util import module_exists

# command -> module; order is the order of ``manifolds --help``.
COMMANDS: dict[str, str] = {
    "router": "services.cli.router",
    "secure": "services.cli.secure",
    "up": "services.cli.up",
    "status": "services.cli.status",
    "log": "services.cli.log",
    "view": "services.viewer.cli",
    "record": "services.datasource.cli",
    "train": "services.trainer.cli",
    "turn": "services.controller.cli",
    "evaluate": "services.controller.evaluate",
    "store": "services.store.cli",
    "demo": "services.demo.command",
}

_HELP_FALLBACK = "(see --help)"


def available_commands() -> dict[str, str]:
    return {name: module for name, module in COMMANDS.items() if module_exists(module)}


def build_parser(commands: dict[str, str], load: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="manifolds",
        description="Manipulation Manifolds: learn dextrous manipulation from demonstration.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in commands.items():
        if name == load:
            module = importlib.import_module(module_name)
            p = sub.add_parser(name, help=module.HELP, description=module.HELP)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            sub.add_parser(name, help=_HELP_FALLBACK, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = available_commands()
    load = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(commands, load if load in commands else None)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
    try:
        return int(args._run(args) or 0)
    except SettingsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
