"""Configuration of the descent-imagery ortho pipeline (one dataclass per stage)."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class FeatureConfig:
    """SIFT extraction and sequential matching (pycolmap, CPU).

    max_num_features: cap on SIFT keypoints per frame, largest scales kept (matching time grows with it).
    max_image_size: frames are downscaled so their longer side is at most this (px) before extraction;
        keypoints are reported in full-resolution pixels.
    sequential_overlap: each frame is matched with this many following frames.
    max_ratio: Lowe ratio-test threshold of the SIFT matcher.
    min_keypoints: a frame with fewer keypoints is reported as blank / featureless.
    """

    max_num_features: int = 4000
    max_image_size: int = 1024
    sequential_overlap: int = 5
    max_ratio: float = 0.8
    min_keypoints: int = 30


@dataclass(frozen=True)
class SfmConfig:
    """Incremental mapping with fixed (known) intrinsics.

    Descent frames move along the optical axis, so the default COLMAP start-pair checks (16 deg
    triangulation angle, 0.95 forward-motion ratio) reject every pair; these defaults relax them.
    init_min_tri_angle_deg: minimum median triangulation angle of the initial pair (deg).
    init_max_forward_motion: maximum forward-motion ratio of the initial pair (1 = pure forward).
    min_tri_angle_deg: minimum triangulation angle to create / keep a 3D point (deg).
    min_num_matches: minimum verified matches for a frame pair to be used.
    """

    init_min_tri_angle_deg: float = 1.0
    init_max_forward_motion: float = 0.99999
    min_tri_angle_deg: float = 0.3
    min_num_matches: int = 15


@dataclass(frozen=True)
class GeoregisterConfig:
    """Ground control from the orbital ortho-image and the bundle adjustment that uses it.

    orbital_max_features: cap on the SIFT keypoints kept from the orbital image (largest scales first).
    pass1_stride: pass 1 (whole-map matching + PnP, the expensive search) tries every this-many-th frame;
        the rest get control from footprint-windowed matching (all frames are tried if none succeeds).
    match_ratio: Lowe ratio for frame-to-orbital descriptor matching.
    min_control_inliers: PnP inliers needed for a frame to count as matched to the orbital map.
    pnp_reprojection_px: RANSAC threshold of the per-frame absolute pose (px).
    sim3_max_error_m: RANSAC threshold of the reconstruction-to-map similarity (m).
    window_gate_px: pass-2 matches must reproject this close to the similarity-predicted pose (px).
    control_sigma_px: expected control reprojection noise (px); also the Huber scale of the adjustment.
    control_outlier_sigma: control observations beyond this many sigma after adjustment are outliers.
    max_control_rms_m: a registration whose control residual RMS (on the ground) exceeds this is rejected.
    """

    orbital_max_features: int = 30000
    pass1_stride: int = 4
    match_ratio: float = 0.8
    min_control_inliers: int = 25
    pnp_reprojection_px: float = 4.0
    sim3_max_error_m: float = 3.0
    window_gate_px: float = 25.0
    control_sigma_px: float = 2.0
    control_outlier_sigma: float = 3.0
    max_control_rms_m: float = 1.5


@dataclass(frozen=True)
class SurfaceConfig:
    """Refined DEM: orbital DTM upsampled and corrected with the triangulated SfM points.

    res_m: output DEM spacing (m).
    correction_sigma_m: Gaussian smoothing of the point-minus-DTM correction field (m).
    min_points_per_cell: correction cells (of correction_sigma_m) need this many points to count.
    max_point_rms_px: only tie points reprojecting this well after adjustment correct the DTM.
    """

    res_m: float = 0.5
    correction_sigma_m: float = 2.0
    min_points_per_cell: int = 2
    max_point_rms_px: float = 1.0


@dataclass(frozen=True)
class MosaicConfig:
    """Ortho-rectification and blending.

    res_m: ortho-mosaic spacing (m/px).
    feather_px: width (frame px) of the ramp that feathers each frame's border.
    gsd_power: per-pixel weight ~ (expected ground error)^-gsd_power: high values let the best frame dominate.
    height_sigma_m: surface-height error (m) assumed in the expected ground error, which adds
        height_sigma_m x tan(off-nadir angle) to the frame's resolution (max(GSD, res_m)) in quadrature;
        larger values prefer nadir views more (1.0 beat 0.3 on dev site seed 3; 0 = resolution only).
    """

    res_m: float = 0.2
    feather_px: float = 48.0
    gsd_power: float = 12.0
    height_sigma_m: float = 1.0


@dataclass(frozen=True)
class OrthoConfig:
    """Everything ``build_ortho`` needs beyond its paths; defaults suit a 1 km sim site and 40 frames.

    seed: seeds every randomised step (RANSAC, mapper).
    num_threads: worker threads for pycolmap / OpenCV.
    """

    features: FeatureConfig = field(default_factory=FeatureConfig)
    sfm: SfmConfig = field(default_factory=SfmConfig)
    georegister: GeoregisterConfig = field(default_factory=GeoregisterConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    mosaic: MosaicConfig = field(default_factory=MosaicConfig)
    seed: int = 0
    num_threads: int = 2
