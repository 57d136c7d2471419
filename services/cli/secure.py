"""``manifolds secure``: bus credentials and the router's access-control config.

``manifolds secure credentials`` writes a random password for every bus user and the
router's ``user:password`` dictionary (``secrets/`` by default: compose's secrets);
``manifolds secure router-config`` prints or writes the router config built from
``shared/keys.py`` (``-o docker/router.json5`` regenerates compose's). The policy itself
is :mod:`shared.bus_access`; docs/operations.md, "Running it securely", explains it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared import bus_access

HELP = "write bus credentials (secrets/) or the router's access-control config"
DEFAULT_DIR = Path("secrets")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    cred = sub.add_parser("credentials", help="a random password for every bus user")
    cred.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="default: ./secrets")
    cred.add_argument("--overwrite", action="store_true", help="new passwords for all")
    conf = sub.add_parser("router-config", help="the router config (json5)")
    conf.add_argument(
        "--dictionary",
        default=bus_access.COMPOSE_DICTIONARY,
        help=f"the router's path of the user:password file (default {bus_access.COMPOSE_DICTIONARY})",
    )
    conf.add_argument("--ros-domain", type=int, default=bus_access.DEFAULT_ROS_DOMAIN)
    conf.add_argument("-o", "--output", type=Path, help="write here (default: stdout)")


def router_config_text(dictionary: str, ros_domain: int) -> str:
    if dictionary == bus_access.COMPOSE_DICTIONARY and ros_domain == bus_access.DEFAULT_ROS_DOMAIN:
        return bus_access.compose_router_config()
    config = bus_access.router_security(dictionary, ros_domain)
    return bus_access.render_json5(config, "Zenoh router config: manifolds secure router-config")


def run(args: argparse.Namespace) -> int:
    if args.what == "credentials":
        files = bus_access.write_credentials(args.dir, overwrite=args.overwrite)
        print(
            f"credentials for {', '.join(files)} in {args.dir}/ (router: {bus_access.DICTIONARY_NAME})"
        )
        return 0
    try:
        text = router_config_text(args.dictionary, args.ros_domain)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        print(f"wrote {args.output}")
    return 0
