"""A small synthetic descent with known truth: textured height field, orbital image + DTM, pinhole frames.

Cheaper than ``sim`` (no reflectance model: the texture is the radiance) so geometry tests run in seconds.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.transform import from_origin
from scipy.ndimage import map_coordinates

from catalog.crs import site_crs
from catalog.ortho.cameras import quat_wxyz_from_matrix


@dataclass(frozen=True)
class SceneConfig:
    """Scene size (m), texture resolution (m/px), descent from alt_top_m to alt_bottom_m over n_frames."""

    size_m: float = 240.0
    tex_res_m: float = 0.1
    n_frames: int = 8
    alt_top_m: float = 200.0
    alt_bottom_m: float = 60.0
    image_px: int = 384
    fov_deg: float = 45.0
    relief_m: float = 4.0
    orbital_res_m: float = 0.5
    dtm_res_m: float = 2.0


def _noise(shape, rng, scales_px, weights):
    """Sum of band-limited Gaussian noise fields (correlation lengths ``scales_px``), each of unit std."""
    out = np.zeros(shape, np.float32)
    for s, w in zip(scales_px, weights):
        step = max(1, int(s // 2))  # draw coarse, blur, upsample: same spectrum, far cheaper for large s
        coarse = rng.standard_normal((shape[0] // step + 2, shape[1] // step + 2)).astype(np.float32)
        coarse = cv2.GaussianBlur(coarse, (0, 0), s / step)
        f = cv2.resize(coarse, None, fx=step, fy=step, interpolation=cv2.INTER_CUBIC)[: shape[0], : shape[1]]
        out += w * f / (f.std() + 1e-9)
    return out


def nadir_rotation(yaw_rad: float = 0.0, tilt_rad: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """World->camera rotation of a downward camera (image up = north at yaw 0) with small tilts."""
    base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ax, ay = tilt_rad
    rx = cv2.Rodrigues(np.array([ax, 0.0, 0.0]))[0]
    ry = cv2.Rodrigues(np.array([0.0, ay, 0.0]))[0]
    return rx @ ry @ base @ yaw.T


def make_scene(out: Path, seed: int = 0, cfg: SceneConfig = SceneConfig(), blank_frames: tuple[int, ...] = (),
               dtm_crs=None) -> dict:
    """Write ``out/{orbital/nac.tif, orbital/dtm.tif, descent/frame_*.png, descent/cameras.json}``.

    ``blank_frames``: indices of frames replaced by a uniform grey image; ``dtm_crs``: CRS written into the
    DTM instead of the site CRS.  Returns truth: texture and height (row 0 north), their transform, frames.
    """
    rng = np.random.default_rng(seed)
    n = int(round(cfg.size_m / cfg.tex_res_m))
    x_west = -cfg.size_m / 2
    y_north = cfg.size_m / 2
    tex = _noise((n, n), rng, [1.5, 4, 12, 40], [0.5, 0.8, 1.0, 0.7])
    tex = (0.5 + 0.12 * tex).clip(0.02, 0.98).astype(np.float32)
    height = (cfg.relief_m * _noise((n, n), rng, [150.0], [1.0])).astype(np.float32)
    crs = site_crs(30.0, 10.0)

    def write_tif(path, arr, res, tcrs=crs):
        path.parent.mkdir(parents=True, exist_ok=True)
        with rasterio.open(path, "w", driver="GTiff", width=arr.shape[1], height=arr.shape[0], count=1,
                           dtype=arr.dtype, crs=tcrs, transform=from_origin(x_west, y_north, res, res)) as ds:
            ds.write(arr, 1)

    f_orb = int(round(cfg.orbital_res_m / cfg.tex_res_m))
    orb = cv2.resize(cv2.GaussianBlur(tex, (0, 0), 0.5 * f_orb), (n // f_orb, n // f_orb), interpolation=cv2.INTER_AREA)
    write_tif(out / "orbital" / "nac.tif", (orb * 255).clip(0, 255).astype(np.uint8), cfg.orbital_res_m)
    f_dtm = int(round(cfg.dtm_res_m / cfg.tex_res_m))
    dtm = cv2.resize(height, (n // f_dtm, n // f_dtm), interpolation=cv2.INTER_AREA)
    dtm = dtm + rng.normal(0, 0.1, dtm.shape).astype(np.float32)
    write_tif(out / "orbital" / "dtm.tif", dtm.astype(np.float32), cfg.dtm_res_m,
              crs if dtm_crs is None else dtm_crs)

    f = cfg.image_px / 2 / np.tan(np.radians(cfg.fov_deg / 2))
    cx = cy = (cfg.image_px - 1) / 2
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    intr = {"fx": f, "fy": f, "cx": cx, "cy": cy, "width": cfg.image_px, "height": cfg.image_px}
    alts = np.geomspace(cfg.alt_top_m, cfg.alt_bottom_m, cfg.n_frames)
    (out / "descent").mkdir(parents=True, exist_ok=True)
    u, v = np.meshgrid(np.arange(cfg.image_px, dtype=float), np.arange(cfg.image_px, dtype=float))
    rays_cam = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], -1).reshape(-1, 3)
    frames = []
    for i, alt in enumerate(alts):
        C = np.array([rng.normal(0, 3), rng.normal(0, 3), alt])
        R = nadir_rotation(rng.normal(0, 0.05), tuple(rng.normal(0, 0.02, 2)))
        d = rays_cam @ R  # camera->world of each ray
        z = np.zeros(len(d))
        for _ in range(5):
            t = (z - C[2]) / d[:, 2]
            X = C + t[:, None] * d
            rows, cols = (y_north - X[:, 1]) / cfg.tex_res_m - 0.5, (X[:, 0] - x_west) / cfg.tex_res_m - 0.5
            z = map_coordinates(height, [rows, cols], order=1, mode="nearest")
        gsd = alt / f
        sigma = 0.5 * gsd / cfg.tex_res_m - 0.5
        blurred = cv2.GaussianBlur(tex, (0, 0), sigma) if sigma > 0.1 else tex
        img = map_coordinates(blurred, [rows, cols], order=1, mode="nearest").reshape(u.shape)
        img = img + rng.normal(0, 0.005, img.shape)
        if i in blank_frames:
            img = np.full_like(img, 0.3)
        name = f"frame_{i:04d}.png"
        cv2.imwrite(str(out / "descent" / name), (img * 255).clip(0, 255).astype(np.uint8))
        frames.append({"name": name, "center_m": C.tolist(), "q_world_to_cam": quat_wxyz_from_matrix(R)})
    (out / "descent" / "cameras.json").write_text(json.dumps({"intrinsics": intr, "frames": frames}))
    return {"texture": tex, "height": height, "transform": from_origin(x_west, y_north, cfg.tex_res_m, cfg.tex_res_m),
            "frames": frames, "K": K, "crs": crs}

