"""Shared plumbing of the ``python -m pipelines.<job>`` command lines: logging set-up and exit codes."""
from __future__ import annotations

import logging
import sys
from collections.abc import Callable

from pipelines.stages import StageError


def configure_logging() -> None:
    """INFO logging with wall-clock timestamps, as every pipeline command prints it."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")


def run_job(job: Callable[[], None]) -> int:
    """Run ``job`` and map failures to one ``error:`` line and an exit code.

    0 on success; 2 for bad input (``ValueError``, ``FileNotFoundError``); 1 for a failed stage (``StageError``).
    """
    try:
        job()
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except StageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0
