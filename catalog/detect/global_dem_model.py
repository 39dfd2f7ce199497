"""Rim scorer of the global-DEM detector: a small rotation-invariant network on polar height images.

Each ray of a polar image (see :func:`catalog.detect.global_dem.polar_profiles`) goes through
the same 1-D convolutions along the radius; the per-ray features are pooled over the rays (mean and
standard deviation, so the score does not depend on where the rays start or their direction) and
joined with the ray-averaged profile and log(D / 8 px) before a two-layer head. Output: the
probability that the circle matches a catalogued crater under the project's matching rule.
"""
from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class ScorerConfig:
    """Network shape: input rays / samples (32 / 24, as ``PolarConfig``), ``channels`` of the ray
    convolutions (16), ``hidden`` units of the head (64), ``clip``: polar heights are clipped to
    +-clip fresh depths (5.0)."""

    n_rays: int = 32
    n_samples: int = 24
    channels: int = 16
    hidden: int = 64
    clip: float = 5.0


class RimScorer(nn.Module):
    """Per-ray 1-D CNN, pooled over rays, plus an MLP head; ``forward`` returns logits (k,)."""

    def __init__(self, config: ScorerConfig = ScorerConfig()) -> None:
        super().__init__()
        self.config = config
        ch = config.channels
        self.ray = nn.Sequential(
            nn.Conv1d(1, ch, 5, padding=2), nn.ReLU(),
            nn.Conv1d(ch, ch, 5, padding=2, stride=2), nn.ReLU(),
            nn.Conv1d(ch, ch, 3, padding=1, stride=2), nn.ReLU())
        ray_len = (config.n_samples + 3) // 4
        self.head = nn.Sequential(nn.Linear(2 * ch * ray_len + config.n_samples + 1, config.hidden), nn.ReLU(),
                                  nn.Linear(config.hidden, 1))

    def forward(self, polar: torch.Tensor, log_diameter: torch.Tensor) -> torch.Tensor:
        """``polar`` (k, n_rays, n_samples) normalised heights, ``log_diameter`` (k,) = log(D / 8 px)."""
        polar = polar.clamp(-self.config.clip, self.config.clip)
        k, rays, samples = polar.shape
        feat = self.ray(polar.reshape(k * rays, 1, samples)).reshape(k, rays, -1)
        pooled = torch.cat([feat.mean(1), feat.std(1), polar.mean(1), log_diameter[:, None]], 1)
        return self.head(pooled)[:, 0]

    def score(self, polar: np.ndarray, diameter_px: np.ndarray, batch: int = 4096) -> np.ndarray:
        """Probabilities (k,) for polar images (k, n_rays, n_samples) of circles of ``diameter_px``."""
        self.eval()
        out = []
        with torch.no_grad():
            for i in range(0, len(polar), batch):
                x = torch.from_numpy(np.ascontiguousarray(polar[i:i + batch], np.float32))
                d = torch.from_numpy(log_diameter(diameter_px[i:i + batch]))
                out.append(torch.sigmoid(self(x, d)).numpy())
        return np.concatenate(out) if out else np.zeros(0, np.float32)


def log_diameter(diameter_px: np.ndarray) -> np.ndarray:
    """The network's size input: log(D / 8 px), float32."""
    return np.log(np.asarray(diameter_px, float) / 8.0).astype(np.float32)


def save_scorer(model: RimScorer, path: Path, info: dict) -> None:
    """Write the state dict, the :class:`ScorerConfig` and ``info`` (training provenance) to ``path``."""
    from catalog.atomic import atomic_path
    with atomic_path(path) as tmp:
        torch.save({"state_dict": model.state_dict(), "config": asdict(model.config),
                    "info": json.loads(json.dumps(info))}, tmp)


@functools.lru_cache(maxsize=2)
def load_scorer(path: Path) -> RimScorer:
    """The scorer saved at ``path`` (cached); ``FileNotFoundError`` naming the file when it is missing."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: global-DEM rim scorer weights not found "
                                "(python -m catalog.detect.global_dem_train rebuilds them)")
    bundle = torch.load(path, map_location="cpu", weights_only=True)
    model = RimScorer(ScorerConfig(**bundle["config"]))
    model.load_state_dict(bundle["state_dict"])
    return model.eval()
