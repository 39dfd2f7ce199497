"""Read a tiled catalog back as one pandas DataFrame (ground side: QA, exports, analysis)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from onboard.tile_schema import TILE_SCHEMA
from onboard.tiles import TileCatalog, check_bbox, read_tile_file


def read_catalog(catalog_dir: str | Path, bbox: Sequence[float] | None = None,
                 columns: Sequence[str] | None = None) -> pd.DataFrame:
    """All craters of the catalog (or those centred in ``bbox``, metres in the site CRS) as a DataFrame.

    ``columns`` defaults to every column but the WKB ``geometry`` and ``bbox`` covering. Each tile is
    checked like the onboard reader does (``ValueError`` naming a damaged file); missing tiles are empty.
    """
    catalog = TileCatalog(catalog_dir)
    wanted = list(columns) if columns is not None else [n for n in TILE_SCHEMA.names if n not in ("geometry", "bbox")]
    tables = []
    for entry in catalog.tiles_for_bbox(bbox):
        path = catalog.catalog_dir / entry.path
        if path.is_file():
            read_tile_file(path, expected_rows=entry.n_craters)
            tables.append(pq.read_table(path, columns=wanted))
    schema = pa.schema([TILE_SCHEMA.field(n) for n in wanted])
    frame = (pa.concat_tables(tables) if tables else schema.empty_table()).to_pandas()
    if bbox is not None:
        xmin, ymin, xmax, ymax = check_bbox(bbox)
        frame = frame[frame.x_m.between(xmin, xmax) & frame.y_m.between(ymin, ymax)].reset_index(drop=True)
    return frame
