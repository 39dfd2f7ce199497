"""Onboard crater-catalog reader: load only the GeoParquet tiles that intersect a map-frame box.

Flight code: pyarrow, numpy and the standard library only. The catalog layout (``manifest.json`` +
one Parquet file per tile) is described in ``docs/ARCHITECTURE.md`` and ``onboard.tile_schema``.
Coordinates are metres in the site's projected CRS (x east, y north).

Typical use while the rover drives: keep one :class:`TileCatalog`, ask it which tiles cover the
area around the rover (:meth:`TileCatalog.tiles_for_bbox`) and load new ones with
:meth:`TileCatalog.read_tile` as they come into range; :class:`TileCache` does that bookkeeping (it holds the
tiles around the rover and reads only the ones that come into range).
"""
from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from onboard.tile_schema import (LUNARNAV_METADATA_KEY, MANIFEST_NAME, READER_COLUMNS, SCHEMA_VERSION,
                                 TILE_SCHEMA)

log = logging.getLogger(__name__)

BBox = tuple[float, float, float, float]
Craters = dict[str, np.ndarray]

_COLUMNS = list(READER_COLUMNS.values())
_EXPECTED_TYPES = {name: TILE_SCHEMA.field(name).type for name in _COLUMNS}
_NUMPY_DTYPES = {key: np.dtype(TILE_SCHEMA.field(col).type.to_pandas_dtype()) for key, col in READER_COLUMNS.items()}


@dataclass(frozen=True)
class TileEntry:
    """One tile of the manifest: ``bounds_m`` = (xmin, ymin, xmax, ymax) in metres, half-open [min, max)."""

    tile_id: str
    path: str  # relative to the catalog directory
    bounds_m: BBox
    n_craters: int

    def intersects(self, bbox: BBox) -> bool:
        """True when the closed box ``bbox`` (metres) overlaps this tile."""
        xmin, ymin, xmax, ymax = self.bounds_m
        return xmin <= bbox[2] and bbox[0] <= xmax and ymin <= bbox[3] and bbox[1] <= ymax

    def contains(self, x_m: float, y_m: float) -> bool:
        """True when the map point (metres) lies in this tile's half-open square."""
        xmin, ymin, xmax, ymax = self.bounds_m
        return xmin <= x_m < xmax and ymin <= y_m < ymax


def empty_craters() -> Craters:
    """A result with no craters (the same keys and dtypes as :func:`read_craters`)."""
    return {key: np.empty(0, dtype=dtype) for key, dtype in _NUMPY_DTYPES.items()}


def check_bbox(bbox: Sequence[float], name: str = "bbox") -> BBox:
    """Return ``bbox`` as a float 4-tuple (xmin, ymin, xmax, ymax); ``ValueError`` naming ``name`` if malformed."""
    try:
        values = tuple(float(v) for v in bbox)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 4 numbers (xmin, ymin, xmax, ymax), got {bbox!r}") from None
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name}: expected 4 finite numbers (xmin, ymin, xmax, ymax), got {bbox!r}")
    if values[0] > values[2] or values[1] > values[3]:
        raise ValueError(f"{name}: min exceeds max in {values}")
    return values  # type: ignore[return-value]


def _parse_manifest(path: Path) -> tuple[float, list[TileEntry]]:
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: catalog manifest not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable catalog manifest ({exc})") from None
    version = manifest.get("schema_version") if isinstance(manifest, dict) else None
    if version != SCHEMA_VERSION:
        raise ValueError(f"{path}: catalog schema_version {version!r}, this reader needs {SCHEMA_VERSION!r}")
    try:
        tiles = [TileEntry(str(t["tile_id"]), str(t["path"]), check_bbox(t["bounds_m"], f"{path}: bounds_m"),
                           int(t["n_craters"])) for t in manifest["tiles"]]
        tile_size = float(manifest["tile_size_m"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: malformed catalog manifest (missing or bad field {exc})") from None
    return tile_size, tiles


def _check_tile_schema(path: Path, schema: pa.Schema) -> None:
    meta = schema.metadata or {}
    try:
        version = json.loads(meta[LUNARNAV_METADATA_KEY]).get("schema_version")
    except (KeyError, ValueError, AttributeError):
        version = None
    if version != SCHEMA_VERSION:
        raise ValueError(f"{path}: tile schema_version {version!r}, this reader needs {SCHEMA_VERSION!r}")
    for name, expected in _EXPECTED_TYPES.items():
        index = schema.get_field_index(name)
        if index < 0:
            raise ValueError(f"{path}: tile lacks column {name!r}")
        if schema.field(index).type != expected:
            raise ValueError(f"{path}: column {name!r} has type {schema.field(index).type}, expected {expected}")


def read_tile_file(path: str | Path, expected_rows: int | None = None) -> Craters:
    """Read one tile file into numpy arrays keyed like :func:`read_craters` (metres, site CRS).

    Raises ``ValueError`` naming the file when it is corrupt, truncated, of another schema version,
    has mismatched columns, or holds a different number of rows than ``expected_rows`` (the manifest's
    count). ``FileNotFoundError`` when it does not exist.
    """
    path = Path(path)
    try:
        parquet = pq.ParquetFile(path, memory_map=True)
        _check_tile_schema(path, parquet.schema_arrow)
        if expected_rows is not None and parquet.metadata.num_rows != expected_rows:
            raise ValueError(f"{path}: tile holds {parquet.metadata.num_rows} craters, manifest says {expected_rows}")
        table = parquet.read(columns=_COLUMNS)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: tile file not found") from None
    except (pa.ArrowException, OSError) as exc:
        raise ValueError(f"{path}: corrupt or truncated tile ({exc})") from None
    return {key: table.column(col).to_numpy() for key, col in READER_COLUMNS.items()}


def concat_craters(parts: Iterable[Craters]) -> Craters:
    """Concatenate crater dicts key by key (empty result when ``parts`` is empty)."""
    parts = list(parts)
    if not parts:
        return empty_craters()
    return {key: np.concatenate([p[key] for p in parts]) for key in READER_COLUMNS}


def select_bbox(craters: Craters, bbox: BBox) -> Craters:
    """Keep the craters whose centre lies in the closed box ``bbox`` (metres)."""
    x, y = craters["x"], craters["y"]
    keep = (x >= bbox[0]) & (x <= bbox[2]) & (y >= bbox[1]) & (y <= bbox[3])
    return {key: values[keep] for key, values in craters.items()}


class TileCatalog:
    """A catalog directory opened through its manifest; tiles are read on demand.

    A tile listed in the manifest whose file is absent reads as an explicit empty result (logged as a
    warning and listed by :meth:`missing_tiles`), so a partially uplinked catalog never crashes the
    rover; a tile that is present but damaged raises ``ValueError`` naming the file.
    """

    def __init__(self, catalog_dir: str | Path):
        self.catalog_dir = Path(catalog_dir)
        self.tile_size_m, self.tiles = _parse_manifest(self.catalog_dir / MANIFEST_NAME)
        self._by_id = {t.tile_id: t for t in self.tiles}

    def tiles_for_bbox(self, bbox: Sequence[float] | None = None) -> list[TileEntry]:
        """Manifest entries of the tiles overlapping ``bbox`` (xmin, ymin, xmax, ymax metres); all when None."""
        if bbox is None:
            return list(self.tiles)
        box = check_bbox(bbox)
        return [t for t in self.tiles if t.intersects(box)]

    def tile_at(self, x_m: float, y_m: float) -> TileEntry | None:
        """The tile containing the map point (metres), or None outside the catalog."""
        return next((t for t in self.tiles if t.contains(x_m, y_m)), None)

    def tile(self, tile_id: str) -> TileEntry:
        """Manifest entry by id; ``ValueError`` when the catalog has no such tile."""
        try:
            return self._by_id[tile_id]
        except KeyError:
            raise ValueError(f"tile_id: {tile_id!r} is not in {self.catalog_dir / MANIFEST_NAME}") from None

    def missing_tiles(self, bbox: Sequence[float] | None = None) -> list[str]:
        """Ids of manifest tiles overlapping ``bbox`` whose files are absent on disk."""
        return [t.tile_id for t in self.tiles_for_bbox(bbox) if not (self.catalog_dir / t.path).is_file()]

    def read_tile(self, entry: TileEntry | str) -> Craters:
        """All craters of one tile (by entry or id); empty when its file is missing."""
        entry = self.tile(entry) if isinstance(entry, str) else entry
        path = self.catalog_dir / entry.path
        if not path.is_file():
            log.warning("%s: tile %s missing, treated as empty", path, entry.tile_id)
            return empty_craters()
        return read_tile_file(path, expected_rows=entry.n_craters)

    def read(self, bbox: Sequence[float] | None = None) -> Craters:
        """Craters whose centre lies in ``bbox`` (metres, closed box), reading only the overlapping tiles."""
        entries = self.tiles_for_bbox(bbox)
        craters = concat_craters(self.read_tile(t) for t in entries)
        return craters if bbox is None else select_bbox(craters, check_bbox(bbox))


def read_craters(catalog_dir: str | Path, bbox: Sequence[float] | None = None) -> Craters:
    """Load the craters inside ``bbox`` = (xmin, ymin, xmax, ymax) metres in the site CRS from a catalog.

    Returns numpy arrays ``x``, ``y`` (m, x east / y north), ``diameter`` (m), ``depth`` (m, NaN when
    unknown), ``sigma`` (1-sigma position error, m) and ``ids`` (int64 crater ids), reading only the
    tiles that intersect ``bbox`` (all tiles when None). See :class:`TileCatalog` for error handling.
    """
    return TileCatalog(catalog_dir).read(bbox)


class TileCache:
    """The tiles around a moving rover, kept in memory: :meth:`window` reads only tiles not already held and
    drops those that left the window, so a reload while driving reads one row or column of tiles, not all.

    ``catalog`` is an open :class:`TileCatalog`; :attr:`reads` counts tile files read so far (a missing tile
    counts once: it is held as an empty result until it leaves the window).
    """

    def __init__(self, catalog: TileCatalog) -> None:
        self.catalog = catalog
        self._held: dict[str, Craters] = {}
        self.reads = 0

    @property
    def tile_ids(self) -> list[str]:
        """Ids of the tiles held now, sorted."""
        return sorted(self._held)

    def window(self, bbox: Sequence[float]) -> Craters:
        """Craters whose centre lies in ``bbox`` (xmin, ymin, xmax, ymax metres, closed), from held tiles plus
        the overlapping tiles not yet held; tiles outside ``bbox`` are released."""
        box = check_bbox(bbox)
        entries = self.catalog.tiles_for_bbox(box)
        wanted = {t.tile_id for t in entries}
        for tile_id in set(self._held) - wanted:
            del self._held[tile_id]
        for entry in entries:
            if entry.tile_id not in self._held:
                self._held[entry.tile_id] = self.catalog.read_tile(entry)
                self.reads += 1
        return select_bbox(concat_craters(self._held[t.tile_id] for t in entries), box)
