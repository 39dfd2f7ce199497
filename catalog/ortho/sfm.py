"""Incremental structure from motion of the descent (pycolmap) with fixed, known intrinsics."""
from __future__ import annotations

import logging
from pathlib import Path

import pycolmap

from catalog.ortho.config import SfmConfig

log = logging.getLogger(__name__)


def mapper_options(cfg: SfmConfig, seed: int, num_threads: int) -> pycolmap.IncrementalPipelineOptions:
    """Incremental-pipeline options for a near-pure forward-motion descent with fixed intrinsics."""
    opts = pycolmap.IncrementalPipelineOptions()
    opts.min_num_matches = cfg.min_num_matches
    opts.multiple_models = True
    opts.min_model_size = 2
    opts.extract_colors = False
    opts.num_threads = num_threads
    opts.random_seed = seed
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    m = opts.mapper
    m.init_min_tri_angle = cfg.init_min_tri_angle_deg
    m.init_max_forward_motion = cfg.init_max_forward_motion
    m.abs_pose_refine_focal_length = False
    m.abs_pose_refine_extra_params = False
    m.ba_local_min_tri_angle = cfg.min_tri_angle_deg
    m.filter_min_tri_angle = cfg.min_tri_angle_deg
    m.random_seed = seed
    m.num_threads = num_threads
    opts.triangulation.min_angle = cfg.min_tri_angle_deg
    opts.triangulation.random_seed = seed
    return opts


def reconstruct(database: Path, image_dir: Path, model_dir: Path, cfg: SfmConfig, seed: int,
                num_threads: int) -> pycolmap.Reconstruction:
    """Run incremental mapping; return the model with the most registered frames (written to ``model_dir``).

    Raises ValueError when no model could be started (no frame pair with enough overlap).
    """
    model_dir.mkdir(parents=True, exist_ok=True)
    log.info("incremental mapping")
    models = pycolmap.incremental_mapping(database, image_dir, model_dir / "all",
                                          options=mapper_options(cfg, seed, num_threads))
    if not models:
        raise ValueError(f"{image_dir}: structure from motion found no pair of frames with enough overlap "
                         f"(>= {cfg.min_num_matches} verified matches and a usable baseline)")
    best = max(models.values(), key=lambda r: r.num_reg_images())
    log.info("SfM: %d model(s); largest has %d frames, %d points, reprojection %.2f px", len(models),
             best.num_reg_images(), best.num_points3D(), best.compute_mean_reprojection_error())
    best.write(model_dir)
    return best


def load_model(model_dir: Path) -> pycolmap.Reconstruction | None:
    """The model written by ``reconstruct``, or None when absent."""
    if not (model_dir / "images.bin").is_file():
        return None
    return pycolmap.Reconstruction(model_dir)
