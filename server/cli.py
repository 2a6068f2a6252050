"""The ``emns`` command line.  Each subcommand lives in its own module under ``server/commands``
with ``register(subparsers)``; heavy imports happen inside the command, not at start-up."""

from __future__ import annotations

import argparse
import importlib
import sys

from control.config import ConfigError

# Modules under server.commands, each providing register(subparsers).
COMMANDS = [
    "info",
    "bench",
    "trial",
    "report",
    "workspace",
    "sysid",
    "track",
    "serve",
    "export",
    "calibrate",
    "tune",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="emns", description="eMNS micro-guidewire console and control stack")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"server.commands.{name}").register(sub)
    return parser


def add_config_arg(p: argparse.ArgumentParser) -> None:
    """The ``--config PATH`` overlay every command takes (repeatable; deep-merged in order)."""
    p.add_argument("--config", action="append", default=[], metavar="PATH",
                   help="YAML overlay deep-merged onto config/default.yaml (repeatable)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc = args.func(args)
    except ConfigError as exc:
        print(f"emns: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
