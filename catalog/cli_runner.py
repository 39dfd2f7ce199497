"""Shared runner for the project's argparse command lines (``python -m catalog``, ``python -m sim``)."""
from __future__ import annotations

import argparse
import logging
import sys


def run_parsed(args: argparse.Namespace) -> int:
    """Configure logging from ``args.verbose`` and run ``args.func(args)``.

    User-input problems (``ValueError``, ``FileNotFoundError``) print one ``error:`` line to stderr and return 2.
    """
    logging.basicConfig(level=logging.DEBUG if getattr(args, "verbose", False) else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
