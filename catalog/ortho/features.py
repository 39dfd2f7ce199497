"""SIFT extraction and sequential matching of the descent frames into a COLMAP database (pycolmap, CPU)."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pycolmap

from catalog.ortho.cameras import Intrinsics
from catalog.ortho.config import FeatureConfig

log = logging.getLogger(__name__)

# COLMAP puts the centre of the top-left pixel at (0.5, 0.5); OpenCV (and our files) at (0, 0).
COLMAP_PIXEL_OFFSET = 0.5
# version of what extract_and_match writes; part of the resume key so a change invalidates cached databases
FEATURES_VERSION = 2


def reader_options(intrinsics: Intrinsics) -> pycolmap.ImageReaderOptions:
    """Fixed PINHOLE camera from the known intrinsics (converted to COLMAP's pixel convention)."""
    opts = pycolmap.ImageReaderOptions()
    opts.camera_model = "PINHOLE"
    opts.camera_params = ",".join(str(v) for v in (intrinsics.fx, intrinsics.fy,
                                                   intrinsics.cx + COLMAP_PIXEL_OFFSET,
                                                   intrinsics.cy + COLMAP_PIXEL_OFFSET))
    return opts


def extract_and_match(frames: list[Path], intrinsics: Intrinsics, database: Path, cfg: FeatureConfig,
                      num_threads: int) -> None:
    """Extract SIFT keypoints of ``frames`` (one shared camera) and match each with its successors.

    Raises ValueError naming the frames that yield (almost) no keypoints, e.g. blank frames.
    """
    image_dir = frames[0].parent
    names = [p.name for p in frames]
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = cfg.max_image_size
    extraction.num_threads = num_threads
    extraction.sift.max_num_features = cfg.max_num_features
    log.info("SIFT extraction on %d frames (<= %d features, <= %d px)", len(names), cfg.max_num_features,
             cfg.max_image_size)
    pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader_options(intrinsics), extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    cap_database_features(database, cfg.max_num_features)
    counts = keypoint_counts(database)
    blank = [name for name in names if counts.get(name, 0) < cfg.min_keypoints]
    if blank:
        raise ValueError(f"{image_dir}: frames with fewer than {cfg.min_keypoints} SIFT keypoints "
                         f"(blank or featureless): {', '.join(blank)}")
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    matching.sift.max_ratio = cfg.max_ratio
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = cfg.sequential_overlap
    pairing.quadratic_overlap = False
    log.info("sequential matching (overlap %d)", cfg.sequential_overlap)
    pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing,
                              device=pycolmap.Device.cpu)


def cap_features(kp: np.ndarray, desc: np.ndarray, scale: np.ndarray,
                 max_features: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_features`` keypoints and their descriptors; ``scale`` (px) is each keypoint's SIFT scale.

    COLMAP's CPU SIFT only drops whole scale levels (finest first) and then adds a keypoint per extra
    orientation, so it returns more than ``max_num_features``; this keeps the largest-scale keypoints,
    the same preference, until the cap is met (order of the kept keypoints unchanged).
    """
    if len(kp) <= max_features:
        return kp, desc
    keep = np.sort(np.argsort(-scale, kind="stable")[:max_features])
    return kp[keep], desc[keep]


def cap_database_features(database: Path, max_features: int) -> None:
    """Trim every image's keypoints and descriptors in ``database`` to ``max_features`` (``cap_features``)."""
    with pycolmap.Database.open(database) as db:
        images = db.read_all_images()
        keypoints = {img.image_id: np.asarray(db.read_keypoints(img.image_id)) for img in images}
        descriptors = {img.image_id: db.read_descriptors(img.image_id) for img in images}
        trimmed = [i for i, kp in keypoints.items() if len(kp) > max_features]
        for i in trimmed:
            kp = keypoints[i]
            # COLMAP keypoints are affine (x, y, a11, a12, a21, a22): SIFT scale = sqrt(|det A|)
            scale = np.sqrt(np.abs(kp[:, 2] * kp[:, 5] - kp[:, 3] * kp[:, 4]))
            kp, data = cap_features(kp, np.asarray(descriptors[i].data), scale, max_features)
            keypoints[i] = np.ascontiguousarray(kp, np.float32)
            descriptors[i] = pycolmap.FeatureDescriptors(descriptors[i].type, np.ascontiguousarray(data))
        if trimmed:  # descriptors cannot be overwritten per image: rewrite them all
            db.clear_descriptors()
            for i, desc in descriptors.items():
                db.write_descriptors(i, desc)
            for i in trimmed:
                db.update_keypoints(i, keypoints[i])
    log.info("SIFT cap: %d of %d frames trimmed to %d keypoints", len(trimmed), len(images), max_features)


def keypoint_counts(database: Path) -> dict[str, int]:
    """Number of keypoints per image name in the database."""
    with pycolmap.Database.open(database) as db:
        return {img.name: db.num_keypoints_for_image(img.image_id) for img in db.read_all_images()}


def read_features(database: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per image name: keypoints (N, 2) in OpenCV pixels and uint8 SIFT descriptors (N, 128)."""
    out = {}
    with pycolmap.Database.open(database) as db:
        for img in db.read_all_images():
            kp = np.asarray(db.read_keypoints(img.image_id))[:, :2] - COLMAP_PIXEL_OFFSET
            out[img.name] = (kp, np.asarray(db.read_descriptors(img.image_id).data))
    return out
