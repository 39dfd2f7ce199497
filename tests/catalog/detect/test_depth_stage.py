"""The map pipeline's depth stage (pipelines.stage_depth) on a resolution-limited DEM."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from catalog.crs import site_crs
from pipelines.stage_config import DepthConfig
from pipelines.stage_depth import PSF_TAG, dem_depth_measurements


def _write_dem(path, psf_m: float | None, res: float = 1.0, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """A DEM with 6 m and 80 m bowls (1.2 m and 16 m deep, 20 % rims) blurred by a 2 m Gaussian PSF."""
    xs = (np.arange(n) + 0.5) * res - n * res / 2.0
    gx, gy = np.meshgrid(xs, xs[::-1])
    x, y, d = np.array([-60.0, 20.0]), np.array([-60.0, 15.0]), np.array([6.0, 80.0])
    height = np.zeros_like(gx)
    for xc, yc, dc in zip(x, y, d):
        rho = np.hypot(gx - xc, gy - yc) / (dc / 2.0)
        depth, rim = 0.2 * dc, 0.04 * dc
        height += np.where(rho <= 1.0, rim - depth * (1.0 - rho ** 2), rim * np.clip(rho, 1.0, None) ** -3.0)
    height = cv2.GaussianBlur(height.astype(np.float32), (0, 0), 2.0 / res)
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs=site_crs(0.0, 0.0).to_wkt(), transform=from_origin(-n * res / 2, n * res / 2, res, res)) as dst:
        dst.write(height, 1)
        if psf_m is not None:
            dst.update_tags(**{PSF_TAG: str(psf_m)})
    return np.column_stack([x, y]), d


def test_psf_tag_corrects_small_crater_depths(tmp_path):
    xy, d = _write_dem(tmp_path / "tagged.tif", psf_m=2.0)
    _write_dem(tmp_path / "plain.tif", psf_m=None)
    tagged = dem_depth_measurements(xy[:, 0], xy[:, 1], d, tmp_path / "tagged.tif", DepthConfig())
    plain = dem_depth_measurements(xy[:, 0], xy[:, 1], d, tmp_path / "plain.tif", DepthConfig())
    assert list(tagged["method"]) == ["model", "rim"]  # 6 m crater unresolved by a 2 m PSF, 80 m resolved
    assert tagged["depth_m"][0] == pytest.approx(1.2, rel=0.1)
    assert plain["depth_m"][0] < 0.85 * 1.2  # no tag, too few craters to estimate: the blurred depth
    np.testing.assert_allclose([tagged["depth_m"][1], plain["depth_m"][1]], 16.0, rtol=0.06)
    assert (tagged["sigma_depth_m"] > 0).all()


def test_bad_psf_tag_is_a_one_line_error(tmp_path):
    _write_dem(tmp_path / "bad.tif", psf_m=None)
    with rasterio.open(tmp_path / "bad.tif", "r+") as dst:
        dst.update_tags(**{PSF_TAG: "two metres"})
    with pytest.raises(ValueError, match="bad.tif"):
        dem_depth_measurements(np.array([0.0]), np.array([0.0]), np.array([10.0]), tmp_path / "bad.tif", DepthConfig())
