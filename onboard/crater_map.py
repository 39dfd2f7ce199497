"""An orbital crater catalog held in memory with a spatial index (map frame, metres)."""
from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree


class CraterMap:
    """Catalog craters in the map frame with a KD-tree over their centres.

    Public, stable attributes (1-D arrays of equal length ``n``): ``x``, ``y`` (centre, metres, x east, y north),
    ``diameter`` (metres), ``depth`` (metres, NaN where unknown), ``sigma`` (1-sigma horizontal position error of
    the catalog, metres; 0 where unknown), ``ids`` (int64 crater ids; ``arange(n)`` when not given).
    Queries return int64 indices into these arrays, sorted ascending.
    """

    def __init__(self, x: Sequence[float], y: Sequence[float], diameter: Sequence[float],
                 depth: Sequence[float] | None = None, sigma: Sequence[float] | None = None,
                 ids: Sequence[int] | None = None) -> None:
        self.x = np.asarray(x, dtype=np.float64).ravel()
        n = len(self.x)
        self.y = np.asarray(y, dtype=np.float64).ravel()
        self.diameter = np.asarray(diameter, dtype=np.float64).ravel()
        self.depth = np.full(n, np.nan) if depth is None else np.asarray(depth, dtype=np.float64).ravel()
        self.sigma = np.zeros(n) if sigma is None else np.asarray(sigma, dtype=np.float64).ravel()
        self.ids = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64).ravel()
        for name in ("y", "diameter", "depth", "sigma", "ids"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: length {len(getattr(self, name))} differs from x ({n})")
        for name in ("x", "y", "diameter", "sigma"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name}: contains NaN or inf")
        if np.any(self.diameter <= 0):
            raise ValueError("diameter: must be > 0")
        if np.any(self.sigma < 0):
            raise ValueError("sigma: must be >= 0")
        self.xy = np.column_stack([self.x, self.y])
        self._tree = cKDTree(self.xy) if n else None

    @classmethod
    def from_parquet(cls, catalog_dir: str | os.PathLike, bbox: tuple[float, float, float, float] | None = None
                     ) -> CraterMap:
        """Craters of a tiled catalog (``onboard.tiles`` format) inside ``bbox`` = (xmin, ymin, xmax, ymax), metres."""
        from onboard import tiles  # lazy: keeps pyarrow out of the import of the estimators

        cols = tiles.read_craters(catalog_dir, bbox)
        return cls(x=cols["x"], y=cols["y"], diameter=cols["diameter"], depth=cols.get("depth"),
                   sigma=cols.get("sigma"), ids=cols.get("ids"))

    def __len__(self) -> int:
        return len(self.x)

    def query_radius(self, x: float, y: float, r: float) -> np.ndarray:
        """Indices of craters whose centre lies within ``r`` metres of map point (``x``, ``y``)."""
        if self._tree is None:
            return np.zeros(0, dtype=np.int64)
        return np.sort(np.asarray(self._tree.query_ball_point((x, y), r), dtype=np.int64))

    def query_bbox(self, xmin: float, ymin: float, xmax: float, ymax: float) -> np.ndarray:
        """Indices of craters whose centre lies in the closed box [xmin, xmax] x [ymin, ymax] (metres)."""
        if xmax < xmin or ymax < ymin:
            raise ValueError(f"bbox: empty box ({xmin}, {ymin}, {xmax}, {ymax})")
        cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
        cand = self.query_radius(cx, cy, float(np.hypot(xmax - xmin, ymax - ymin)) / 2.0 + 1e-9)
        keep = (self.x[cand] >= xmin) & (self.x[cand] <= xmax) & (self.y[cand] >= ymin) & (self.y[cand] <= ymax)
        return cand[keep]

    def subset(self, idx: np.ndarray) -> CraterMap:
        """A new map with the craters ``idx`` (indices or boolean mask), ids preserved."""
        return CraterMap(self.x[idx], self.y[idx], self.diameter[idx], self.depth[idx], self.sigma[idx], self.ids[idx])

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the crater centres, metres; raises ValueError on an empty map."""
        if not len(self):
            raise ValueError("CraterMap: empty map has no bounds")
        return float(self.x.min()), float(self.y.min()), float(self.x.max()), float(self.y.max())
