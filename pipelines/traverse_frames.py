"""Sensor frames of a simulated drive for the closed-loop replay.

Lidar scans and fixed-pan stereo pairs come from the drive's log (``sim.traverse.record_traverse``). With active
pointing the onboard localizer chooses the stereo mast pan frame by frame (``onboard.Localizer.look_pan``), so
those pairs cannot be logged in advance: they are rendered on demand at the true pose and the chosen pan, and
cached under ``sim/stereo_pan/<drive key>/<pan>/`` so that the other localizer, or a re-run of the same drive,
reuses them (the key hashes the true poses, the seed, the camera, the site's terrain and the simulator's code, so a
changed drive, a rebuilt site or an edited renderer never reads stale frames).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from catalog.source_digest import source_digest
from onboard import Pose
from pipelines.stages import read_record
from sim.io import write_json, write_png
from sim.rover import StereoConfig


class SensorFrames:
    """Frames of the drive logged in ``sim_dir`` over the site ``site_dir`` (its terrain is loaded on the first
    on-demand render); ``poses`` are the drive's true poses (``poses.parquet``) and ``seed`` its seed."""

    def __init__(self, site_dir: Path, sim_dir: Path, poses: pd.DataFrame, seed: int) -> None:
        self.site_dir = Path(site_dir)
        self.sim_dir = Path(sim_dir)
        self.poses = poses.set_index("step")
        self.seed = seed
        self.camera = StereoConfig()           # the pair the drive's simulator logs (sim.traverse.TraverseConfig)
        self.calib = json.loads((self.sim_dir / "calib.json").read_text())
        digest = hashlib.sha1(poses[["x_m", "y_m", "heading_rad"]].to_numpy().tobytes())
        digest.update(f"{seed}|{self.camera!r}|{_site_digest(self.site_dir)}|{source_digest('sim')}".encode())
        self.cache_dir = self.sim_dir / "stereo_pan" / digest.hexdigest()[:12]
        self._terrain = None
        self._sun: dict[str, float] | None = None
        self.rendered = 0     # pairs rendered on demand by this object (not found in the cache)

    def lidar(self, step: int) -> dict[str, Any]:
        """``Localizer.step`` keyword arguments for the logged lidar scan of ``step``."""
        with np.load(self.sim_dir / "lidar" / f"scan_{step:04d}.npz") as z:
            return {"scan": z["points"]}

    def stereo(self, step: int) -> dict[str, Any]:
        """``Localizer.step`` keyword arguments for the logged stereo pair of ``step`` (the drive's fixed pans)."""
        frames = self.calib.get("stereo_frames")
        return {"stereo": (_read_gray(self.sim_dir / "stereo" / f"left_{step:04d}.png"),
                           _read_gray(self.sim_dir / "stereo" / f"right_{step:04d}.png"),
                           frames[step] if frames else self.calib["stereo"])}

    def stereo_at(self, step: int, pan_deg: float) -> dict[str, Any]:
        """``Localizer.step`` keyword arguments for the stereo pair of ``step`` with the mast at ``pan_deg`` (deg
        CCW from the rover's +x, rounded to 0.1 deg), rendered at the true pose unless already cached."""
        folder = self.cache_dir / f"{pan_deg:+06.1f}"
        left, right, calib = (folder / f"left_{step:04d}.png", folder / f"right_{step:04d}.png",
                              folder / f"calib_{step:04d}.json")
        if not calib.is_file():           # written last, so its presence means the pair is complete
            self._render(step, round(pan_deg, 1), left, right, calib)
        return {"stereo": (_read_gray(left), _read_gray(right), json.loads(calib.read_text()))}

    def _render(self, step: int, pan_deg: float, left: Path, right: Path, calib: Path) -> None:
        from sim.site import load_terrain
        from sim.traverse import stereo_frame

        if self._terrain is None:           # the site is read once, on the first render
            self._terrain = load_terrain(self.site_dir)
            self._sun = json.loads((self.site_dir / "site.json").read_text())["sun"]
        sun = self._sun
        row = self.poses.loc[step]
        img_l, img_r, frame_calib = stereo_frame(self._terrain, Pose(row.x_m, row.y_m, row.heading_rad),
                                                 self.camera, sun["azimuth_deg"], sun["incidence_deg"],
                                                 self.seed, step, pan_deg)
        write_png(left, img_l)
        write_png(right, img_r)
        write_json(calib, frame_calib)
        self.rendered += 1


def _site_digest(site_dir: Path) -> str:
    """What the site's terrain is: the output digest of its build stage (``stage.json``), else ``site.json``'s
    bytes (a site not built by the stage runner)."""
    record = read_record(site_dir)
    if record is not None and "digest" in record:
        return str(record["digest"])
    return hashlib.sha1((site_dir / "site.json").read_bytes()).hexdigest()


def _read_gray(path: Path) -> np.ndarray:
    """A logged 8-bit greyscale frame; FileNotFoundError naming the file when it is missing or unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(f"{path}: missing or unreadable frame")
    return img
