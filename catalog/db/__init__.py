"""Crater database: tiled GeoParquet 1.1 catalogs, their validation and interop exports.

``write_catalog`` writes, ``read_catalog`` reads back as a DataFrame, ``validate_catalog`` checks a
directory; the tile format itself is defined in ``onboard.tile_schema``.
"""
from catalog.db.reader import read_catalog
from catalog.db.validate import validate_catalog
from catalog.db.writer import CatalogConfig, write_catalog

__all__ = ["CatalogConfig", "read_catalog", "validate_catalog", "write_catalog"]
