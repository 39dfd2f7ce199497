"""Descent-imagery ortho pipeline: pycolmap SfM, georegistration to the orbital map, DEM, 0.2 m/px mosaic."""
from catalog.ortho.config import OrthoConfig
from catalog.ortho.pipeline import build_ortho

__all__ = ["OrthoConfig", "build_ortho"]
