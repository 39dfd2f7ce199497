"""Resumable, atomic pipeline stages (make-like): each stage writes ``build/NAME/<stage>/`` once.

A stage's *key* hashes its parameters, the content hashes of its external input files and of the
source code it runs, and the output digests of the stages it depends on. ``<stage>/stage.json``
records the key, the files written and a summary; a stage whose key and files are unchanged is skipped. A stage runs in a temporary
sibling folder that replaces the old output only on success, so a failing stage leaves every
earlier output (its own previous one included) intact and raises :class:`StageError` naming it.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from catalog.atomic import write_text_atomic
from catalog.source_digest import source_digest

log = logging.getLogger(__name__)

RECORD_NAME = "stage.json"
_HASH_CHUNK = 1 << 20


class StageError(RuntimeError):
    """A stage failed; the message starts with the stage name and gives the cause."""

    def __init__(self, stage: str, cause: BaseException):
        super().__init__(f"stage '{stage}' failed: {type(cause).__name__}: {cause}")
        self.stage = stage


@dataclass(frozen=True)
class StageContext:
    """What a running stage sees: its temporary output folder and the finished upstream folders."""

    name: str
    out_dir: Path
    build_dir: Path
    params: Mapping[str, Any]

    def upstream(self, stage: str) -> Path:
        """Output folder of a finished upstream stage."""
        return self.build_dir / stage


@dataclass(frozen=True)
class Stage:
    """One step: ``run(ctx)`` writes into ``ctx.out_dir`` and returns a JSON-able summary dict.

    deps: names of upstream stages whose outputs it reads; inputs: external files it reads (hashed);
    params: JSON-able parameters; code: modules or packages whose source it runs (hashed, so editing
    the code reruns the stage). All are part of the key: changing one reruns the stage and, when its
    output changes, its dependants.
    """

    name: str
    run: Callable[[StageContext], Mapping[str, Any] | None]
    deps: tuple[str, ...] = ()
    inputs: tuple[Path, ...] = ()
    params: Mapping[str, Any] = field(default_factory=dict)
    code: tuple[str, ...] = ()


@dataclass(frozen=True)
class StageResult:
    """Outcome of one stage: ``status`` is "ran" or "skipped"; ``summary`` is what ``run`` returned."""

    name: str
    status: str
    summary: Mapping[str, Any]
    seconds: float


def file_sha256(path: Path) -> str:
    """SHA-256 hex digest of a file's content."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_HASH_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _output_files(out_dir: Path) -> dict[str, int]:
    return {p.relative_to(out_dir).as_posix(): p.stat().st_size for p in sorted(out_dir.rglob("*"))
            if p.is_file() and p.name != RECORD_NAME}


def _output_digest(out_dir: Path, files: Mapping[str, int]) -> str:
    digest = hashlib.sha256()
    for rel in files:
        digest.update(rel.encode())
        digest.update(file_sha256(out_dir / rel).encode())
    return digest.hexdigest()


def read_record(stage_dir: Path) -> dict[str, Any] | None:
    """The ``stage.json`` of a finished stage folder, or None when absent or unreadable."""
    try:
        return json.loads((stage_dir / RECORD_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _input_hashes(stage: Stage) -> dict[str, str]:
    hashes = {}
    for path in stage.inputs:
        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: input of stage '{stage.name}' not found")
        hashes[str(path)] = file_sha256(Path(path))
    return hashes


def _stage_key(stage: Stage, build_dir: Path) -> tuple[str, dict[str, Any]]:
    deps = {}
    for dep in stage.deps:
        record = read_record(build_dir / dep)
        if record is None:
            raise RuntimeError(f"upstream stage '{dep}' has no output in {build_dir}")
        deps[dep] = record["digest"]
    basis = {"stage": stage.name, "params": stage.params, "inputs": _input_hashes(stage), "deps": deps,
             "code": {module: source_digest(module) for module in stage.code}}
    key = hashlib.sha256(json.dumps(basis, sort_keys=True, default=str).encode()).hexdigest()
    return key, basis


def _up_to_date(stage_dir: Path, key: str) -> dict[str, Any] | None:
    record = read_record(stage_dir)
    if record is None or record.get("key") != key:
        return None
    files = record.get("files", {})
    if any(not (stage_dir / rel).is_file() or (stage_dir / rel).stat().st_size != size for rel, size in files.items()):
        return None
    return record


def _swap_into_place(tmp_dir: Path, stage_dir: Path) -> None:
    old = stage_dir.with_name(f".{stage_dir.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if stage_dir.exists():
        os.replace(stage_dir, old)
    os.replace(tmp_dir, stage_dir)
    shutil.rmtree(old, ignore_errors=True)


def run_stage(stage: Stage, build_dir: Path, force: bool = False) -> StageResult:
    """Run ``stage`` into ``build_dir/<name>`` unless it is up to date (or ``force``)."""
    stage_dir = build_dir / stage.name
    try:
        key, basis = _stage_key(stage, build_dir)
    except (OSError, RuntimeError, ValueError) as exc:
        raise StageError(stage.name, exc) from exc
    record = None if force else _up_to_date(stage_dir, key)
    if record is not None:
        log.info("stage %-13s up to date, skipped", stage.name)
        return StageResult(stage.name, "skipped", record.get("summary", {}), 0.0)

    log.info("stage %-13s running", stage.name)
    tmp_dir = stage_dir.with_name(f".{stage.name}.tmp")
    shutil.rmtree(tmp_dir, ignore_errors=True)
    tmp_dir.mkdir(parents=True)
    t0 = time.perf_counter()
    try:
        summary = dict(stage.run(StageContext(stage.name, tmp_dir, build_dir, stage.params)) or {})
        files = _output_files(tmp_dir)
        record = {**basis, "key": key, "files": files, "digest": _output_digest(tmp_dir, files),
                  "summary": summary, "seconds": round(time.perf_counter() - t0, 3)}
        write_text_atomic(tmp_dir / RECORD_NAME, json.dumps(record, indent=1, default=str))
        _swap_into_place(tmp_dir, stage_dir)
    except Exception as exc:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise StageError(stage.name, exc) from exc
    seconds = time.perf_counter() - t0
    log.info("stage %-13s done in %.1f s", stage.name, seconds)
    return StageResult(stage.name, "ran", summary, seconds)


def run_stages(stages: Sequence[Stage], build_dir: str | Path, force: Sequence[str] = ()) -> list[StageResult]:
    """Run ``stages`` in order (each after its deps) into ``build_dir``; names in ``force`` always rerun.

    Stops at the first failure with :class:`StageError`; finished stages keep their outputs.
    """
    build_dir = Path(build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    names = [s.name for s in stages]
    unknown = set(force) - set(names)
    if unknown:
        raise ValueError(f"force: unknown stage(s) {sorted(unknown)}; stages are {names}")
    results = []
    for stage in stages:
        bad = [d for d in stage.deps if d not in names[: names.index(stage.name)]]
        if bad:
            raise ValueError(f"stage '{stage.name}': dependencies {bad} are not earlier stages")
        results.append(run_stage(stage, build_dir, force=stage.name in force))
    return results
