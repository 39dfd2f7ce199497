"""Digest of Python source code, so caches and stage records can tell when the code that made them changed."""
from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path


def source_digest(module: str) -> str:
    """SHA-256 over the ``.py`` sources of a module, or of every module of a package (not imported). Raises
    ValueError naming the module when it is not found."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ValueError(f"code: module {module!r} not found")
    if spec.submodule_search_locations:
        files = sorted(p for root in spec.submodule_search_locations for p in Path(root).rglob("*.py"))
    else:
        files = [Path(spec.origin)]
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()
