"""Synthetic training images from ``sim``: random sun, resolution and sensor per seed, cached as .npz.

Each seed draws a terrain, renders it NAC-like and converts the crater truth to image pixels. Craters too
subdued to be counted by a human (or by the real labels we adapt to) become "don't care" discs instead of
positives: by default (``label_rule="apparent"``, since round 9) those that the evaluation's visible-truth rule
drops (apparent depth / D under 0.05, or obliterated; ``catalog.detect.eval_sets.VisibleTruth``), so that training
and scoring count the same craters; with ``label_rule="degradation"`` (the rule before) those with
``degradation >= SynthConfig.visible_degradation``.
"""
from __future__ import annotations

import functools
import hashlib
import json
import logging
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from catalog.atomic import atomic_path
from catalog.detect.cnn.sources import Source
from catalog.source_digest import source_digest

log = logging.getLogger(__name__)

LABEL_RULES = ("degradation", "apparent")
#: the code that renders and labels the synthetic images (part of the cache key)
RENDER_CODE = ("sim", "catalog.detect.cnn.synthetic", "catalog.detect.eval_sets")
DEFAULT_CACHE = Path(__file__).resolve().parents[3] / "build" / "cnn_data"


@dataclass(frozen=True)
class SynthConfig:
    """Ranges the per-seed rendering parameters are drawn from (uniform unless noted).

    image_px: side of each image, pixels (512).
    res_m_range: image resolution, m/px, log-uniform (0.3, 1.2); the terrain is drawn at half of it.
    incidence_deg_range: sun incidence from the zenith, degrees (20, 85); azimuth is uniform 0-360.
    full_well_range: sensor electrons at full scale, log-uniform (1500, 20000): the shot-noise level.
    psf_sigma_range: sensor PSF sigma, pixels (0.4, 1.1).
    visible_degradation: craters at or above this degradation are ignored, not positives (0.8; rule "degradation").
    label_rule: which craters are positives: "apparent" (the evaluation's visible-truth rule on the final height
        field, no size cut; the default) or "degradation" (formed degradation under ``visible_degradation``).
    """

    image_px: int = 512
    res_m_range: tuple[float, float] = (0.3, 1.2)
    incidence_deg_range: tuple[float, float] = (20.0, 85.0)
    full_well_range: tuple[float, float] = (1500.0, 20000.0)
    psf_sigma_range: tuple[float, float] = (0.4, 1.1)
    visible_degradation: float = 0.8
    label_rule: str = "apparent"

    def __post_init__(self) -> None:
        if self.label_rule not in LABEL_RULES:
            raise ValueError(f"label_rule: expected one of {LABEL_RULES}, got {self.label_rule!r}")

    def key(self) -> str:
        """Short hash of the configuration and of the source of :data:`RENDER_CODE`, naming the cache files (so an
        edited renderer or labelling rule never reads stale images)."""
        fields = {**asdict(self), "code": {module: source_digest(module) for module in RENDER_CODE}}
        return hashlib.sha1(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:10]


def render_sample(seed: int, config: SynthConfig = SynthConfig()) -> Source:
    """One synthetic :class:`Source` (uint8 NAC-like image scaled to [0, 1]) for ``seed``."""
    from sim.orbital import SensorNoise, orbital_image
    from sim.terrain import TerrainConfig, make_terrain

    rng = np.random.default_rng(seed)
    res = float(np.exp(rng.uniform(*np.log(config.res_m_range))))
    azimuth, incidence = float(rng.uniform(0.0, 360.0)), float(rng.uniform(*config.incidence_deg_range))
    noise = SensorNoise(full_well_e=float(np.exp(rng.uniform(*np.log(config.full_well_range)))))
    psf = float(rng.uniform(*config.psf_sigma_range))
    terrain = make_terrain(TerrainConfig(size_m=config.image_px * res, res_m=res / 2.0), seed=seed)
    image, transform = orbital_image(terrain, res, azimuth, incidence, seed=seed, psf_sigma_px=psf, noise=noise)
    truth = terrain.craters
    col = (truth["x_m"].to_numpy() - transform.c) / transform.a - 0.5
    row = (truth["y_m"].to_numpy() - transform.f) / transform.e - 0.5
    circles = np.column_stack([col, row, truth["diameter_m"].to_numpy() / transform.a]).astype(np.float32)
    visible = positive_craters(truth, config)
    return Source(name=f"sim_{seed}", image=image.astype(np.float32) / 255.0, craters=circles[visible],
                  kind="sim", ignored=circles[~visible])


def positive_craters(craters: pd.DataFrame, config: SynthConfig = SynthConfig()) -> np.ndarray:
    """Bool mask over a sim crater table (``sim.terrain``'s truth): which craters are training positives under
    ``config.label_rule`` (the rest are don't-care)."""
    if config.label_rule == "apparent":
        from catalog.detect.eval_sets import apparent_visible
        return apparent_visible(craters)
    return craters["degradation"].to_numpy() < config.visible_degradation


def load_synthetic(seeds: range | list[int], cache_dir: str | Path, config: SynthConfig = SynthConfig(),
                   workers: int = 1) -> list[Source]:
    """Synthetic sources for ``seeds``, rendered once and cached under ``cache_dir`` (atomic .npz files); images not
    yet cached are rendered in ``workers`` processes (each seed's image depends on its seed only)."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    key = config.key()
    paths = {seed: cache_dir / f"sim_{key}_{seed}.npz" for seed in seeds}
    missing = [seed for seed, path in paths.items() if not path.is_file()]
    render = functools.partial(_render_to_cache, config=config)
    targets = [paths[seed] for seed in missing]
    if len(missing) > 1 and workers > 1:  # spawned, not forked: the parent may hold torch's thread pools
        with ProcessPoolExecutor(min(workers, len(missing)), mp_context=multiprocessing.get_context("spawn")) as pool:
            for _ in tqdm(pool.map(render, missing, targets), total=len(missing), desc="synthetic images",
                          unit="img", leave=False):
                pass
    else:
        for seed, path in tqdm(list(zip(missing, targets)), desc="synthetic images", unit="img", leave=False):
            render(seed, path)
    out = []
    for seed, path in paths.items():
        with np.load(path) as f:
            out.append(Source(name=f"sim_{seed}", image=f["image"], craters=f["craters"], kind="sim",
                              ignored=f["ignored"]))
    log.info("%d synthetic images (%s; %d rendered)", len(out), cache_dir, len(missing))
    return out


def _render_to_cache(seed: int, path: Path, config: SynthConfig) -> None:
    """Render ``seed`` and write it atomically to its cache file ``path``."""
    source = render_sample(seed, config)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, image=source.image, craters=source.craters, ignored=source.ignored)
