"""``python -m catalog <command>``: the ground-side command line.

Each sub-command lives in its own module exposing ``register(subparsers)``, which adds
a parser whose ``func`` attribute runs the command and returns an exit code.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from catalog.cli_runner import run_parsed

# command name -> module providing register(subparsers)
COMMANDS = {
    "detect": "catalog.detect.cli",
    "ortho": "catalog.ortho.cli",
    "export": "catalog.db.cli",
}


def build_parser() -> argparse.ArgumentParser:
    """Parser with every available sub-command registered."""
    parser = argparse.ArgumentParser(prog="python -m catalog", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for module_name in COMMANDS.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and module_name.startswith(exc.name):
                continue  # sub-command not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; errors in the user's input print one line and exit 2."""
    return run_parsed(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
