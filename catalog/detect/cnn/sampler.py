"""Random training patches: crop at a random scale, augment, normalise, render targets.

The scale jitter (source pixels per patch pixel, log-distributed) is what teaches one set of weights
every pyramid level: a crater of D source pixels appears as D / scale patch pixels. Augmentations
(rot90/flip, gamma, blur, noise) stand in for the sun directions and sensors the sources lack.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from catalog.detect.cnn.model import ModelConfig
from catalog.detect.cnn.preprocess import input_to_level_px, normalize
from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.targets import TargetConfig, render_targets


@dataclass(frozen=True)
class SamplerConfig:
    """Patch sampling and augmentation.

    patch_px: patch side, pixels (128; a multiple of 16).
    scale_min, scale_max: source pixels per patch pixel, bounds of the scale jitter (0.7, 8.0);
        capped by the source size.
    small_scale_max: half of the patches draw their scale from [scale_min, small_scale_max] (1.6),
        favouring the 8-20 px craters that dominate real counts; the rest from the full range.
    nac_fraction: share of patches from real NAC sources when both kinds exist (0.5).
    gamma_range: gamma applied to the (clipped, [0, 1]-scaled) patch (0.7, 1.4).
    blur_probability, blur_sigma_max: chance and maximum sigma (px) of a Gaussian blur (0.3, 1.0).
    noise_max: maximum additive Gaussian noise, as a fraction of the patch's robust std (0.15).
    """

    patch_px: int = 128
    scale_min: float = 0.7
    scale_max: float = 8.0
    small_scale_max: float = 1.6
    nac_fraction: float = 0.5
    gamma_range: tuple[float, float] = (0.7, 1.4)
    blur_probability: float = 0.3
    blur_sigma_max: float = 1.0
    noise_max: float = 0.15


class PatchSampler:
    """Draws training batches from a list of :class:`Source` images with a seeded generator."""

    def __init__(self, sources: list[Source], model: ModelConfig, config: SamplerConfig = SamplerConfig(),
                 targets: TargetConfig = TargetConfig(), seed: int = 0) -> None:
        if not sources:
            raise ValueError("sources: no training images")
        if config.patch_px % 16:
            raise ValueError(f"patch_px: must be a multiple of 16, got {config.patch_px}")
        self.model, self.config, self.targets = model, config, targets
        self.rng = np.random.default_rng(seed)
        self.by_kind = {kind: [s for s in sources if s.kind == kind] for kind in sorted({s.kind for s in sources})}

    def _pick_source(self, nac_fraction: float) -> Source:
        kinds = list(self.by_kind)
        if len(kinds) == 2 and "nac" in kinds:
            kind = "nac" if self.rng.random() < nac_fraction else next(k for k in kinds if k != "nac")
        else:
            kind = kinds[int(self.rng.integers(len(kinds)))]
        pool = self.by_kind[kind]
        area = np.array([s.image.size for s in pool], float)
        return pool[int(self.rng.choice(len(pool), p=area / area.sum()))]

    def _pick_scale(self, source: Source) -> float:
        cfg = self.config
        top = min(cfg.scale_max, min(source.image.shape) / cfg.patch_px)
        high = min(top, cfg.small_scale_max) if self.rng.random() < 0.5 else top
        return float(np.exp(self.rng.uniform(np.log(cfg.scale_min), np.log(max(high, cfg.scale_min)))))

    def _photometric(self, patch: np.ndarray) -> np.ndarray:
        cfg, rng = self.config, self.rng
        lo, hi = np.percentile(patch, (0.5, 99.5))
        patch = np.clip((patch - lo) / max(hi - lo, 1e-6), 0.0, 1.0) ** rng.uniform(*cfg.gamma_range)
        if rng.random() < cfg.blur_probability:
            patch = cv2.GaussianBlur(patch, (0, 0), rng.uniform(0.3, cfg.blur_sigma_max))
        noise = rng.uniform(0.0, cfg.noise_max) * (np.subtract(*np.percentile(patch, (75, 25)))) / 1.349
        return (patch + rng.normal(0.0, 1.0, patch.shape) * noise).astype(np.float32)

    def sample(self, nac_fraction: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One augmented patch (P, P) float32 (normalised), its craters (k, 3) and ignored circles (j, 3)
        in patch pixels; ``nac_fraction`` overrides the configured share of real patches."""
        p = self.config.patch_px
        source = self._pick_source(self.config.nac_fraction if nac_fraction is None else nac_fraction)
        h, w = source.image.shape
        side = min(int(round(p * self._pick_scale(source))), h, w)
        x0, y0 = int(self.rng.integers(0, w - side + 1)), int(self.rng.integers(0, h - side + 1))
        patch = cv2.resize(source.image[y0:y0 + side, x0:x0 + side], (p, p),
                           interpolation=cv2.INTER_AREA if side > p else cv2.INTER_LINEAR)
        scale = side / p
        circles = np.concatenate([source.craters, source.ignored]).reshape(-1, 3).astype(np.float32)
        is_crater = np.arange(len(circles)) < len(source.craters)
        circles = np.column_stack([input_to_level_px(circles[:, 0] - x0, scale),
                                   input_to_level_px(circles[:, 1] - y0, scale), circles[:, 2] / scale])
        half = 0.5 * circles[:, 2]
        inside = ((circles[:, 0] > -half) & (circles[:, 0] < p + half)
                  & (circles[:, 1] > -half) & (circles[:, 1] < p + half))
        patch, circles = self._geometric(patch, circles[inside])
        is_crater = is_crater[inside]
        return normalize(self._photometric(patch)), circles[is_crater], circles[~is_crater]

    def _geometric(self, patch: np.ndarray, craters: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Random flip and quarter turn of a square patch, applied to the crater centres too."""
        p = patch.shape[0] - 1
        craters = craters.copy()
        if self.rng.random() < 0.5:
            patch = patch[:, ::-1]
            craters[:, 0] = p - craters[:, 0]
        for _ in range(int(self.rng.integers(4))):  # np.rot90: (col, row) -> (row, p - col)
            patch = np.rot90(patch)
            craters[:, :2] = np.column_stack([craters[:, 1], p - craters[:, 0]])
        return np.ascontiguousarray(patch), craters

    def batch(self, n: int, nac_fraction: float | None = None) -> dict[str, torch.Tensor]:
        """``n`` patches as tensors: ``image`` (n,1,P,P), ``heat``/``heat_weight``/``regression_weight``
        (n,1,G,G) and ``regression`` (n,3,G,G)."""
        images, parts = [], []
        for _ in range(n):
            patch, craters, ignored = self.sample(nac_fraction)
            images.append(patch)
            parts.append(render_targets(craters, self.config.patch_px, self.model, self.targets, ignored))
        stack = lambda name: torch.from_numpy(np.stack([getattr(t, name) for t in parts]))  # noqa: E731
        return {"image": torch.from_numpy(np.stack(images))[:, None],
                "heat": stack("heat")[:, None], "heat_weight": stack("heat_weight")[:, None],
                "regression": stack("regression"), "regression_weight": stack("regression_weight")[:, None]}
