"""Rim scorer of the global-DEM detector: a small rotation-invariant network on polar height images.

Each ray of a polar image (see :func:`catalog.detect.global_dem.polar_profiles`), as two channels
(the heights and the heights over the image's own relief), goes through the same 1-D convolutions
along the radius; the per-ray features are pooled over the rays (mean and
standard deviation, so the score does not depend on where the rays start or their direction) and
joined with the ray-averaged profile and log(D / 8 px) before a two-layer head. Output: the
probability that the circle matches a catalogued crater under the project's matching rule.
"""
from __future__ import annotations

import functools
import io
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
    +-clip fresh depths (5.0).

    relief_channel: also feed each polar image divided by its own relief (standard deviation of the
        clipped heights, floored at ``relief_floor`` fresh depths, 0.05) as a second ray channel, and
        log(relief) to the head, so shallow degraded craters reach the convolutions at full contrast
        (True; on LDEM_4 0-90 E, two-fold by longitude, it raised precision by 0.02-0.05 at every cut
        0.4-0.9, recall within one crater of 158 or better; False = the single-channel network of the
        first weights).
    """

    n_rays: int = 32
    n_samples: int = 24
    channels: int = 16
    hidden: int = 64
    clip: float = 5.0
    relief_channel: bool = True
    relief_floor: float = 0.05


class RimScorer(nn.Module):
    """Per-ray 1-D CNN, pooled over rays, plus an MLP head; ``forward`` returns logits (k,)."""

    def __init__(self, config: ScorerConfig = ScorerConfig()) -> None:
        super().__init__()
        self.config = config
        ch = config.channels
        self.ray = nn.Sequential(
            nn.Conv1d(2 if config.relief_channel else 1, ch, 5, padding=2), nn.ReLU(),
            nn.Conv1d(ch, ch, 5, padding=2, stride=2), nn.ReLU(),
            nn.Conv1d(ch, ch, 3, padding=1, stride=2), nn.ReLU())
        ray_len = (config.n_samples + 3) // 4
        n_scalars = 2 if config.relief_channel else 1
        self.head = nn.Sequential(nn.Linear(2 * ch * ray_len + config.n_samples + n_scalars, config.hidden), nn.ReLU(),
                                  nn.Linear(config.hidden, 1))

    def forward(self, polar: torch.Tensor, log_diameter: torch.Tensor) -> torch.Tensor:
        """``polar`` (k, n_rays, n_samples) normalised heights, ``log_diameter`` (k,) = log(D / 8 px)."""
        polar = polar.clamp(-self.config.clip, self.config.clip)
        k, rays, samples = polar.shape
        channels, scalars = [polar], [log_diameter[:, None]]
        if self.config.relief_channel:
            relief = polar.reshape(k, -1).std(1).clamp_min(self.config.relief_floor)
            channels.append(polar / relief[:, None, None])
            scalars.append(torch.log(relief)[:, None])
        rays_in = torch.stack(channels, 2).reshape(k * rays, len(channels), samples)
        feat = self.ray(rays_in).reshape(k, rays, -1)
        pooled = torch.cat([feat.mean(1), feat.std(1), polar.mean(1), *scalars], 1)
        return self.head(pooled)[:, 0]

    def score(self, polar: np.ndarray, diameter_px: np.ndarray, batch: int = 256, threads: int = 1) -> np.ndarray:
        """Probabilities (k,) for polar images (k, n_rays, n_samples) of circles of ``diameter_px``.

        Runs in batches of ``batch`` hypotheses on ``threads`` torch CPU threads (restored afterwards):
        the per-ray convolutions are tiny, so small batches stay in cache and one thread wastes nothing
        (measured on the shared 2-core machine: 1.0 s CPU per 4096 hypotheses at batch 256 on one
        thread, 2.3-2.8 s with two threads or batch 4096).
        """
        self.eval()
        out = []
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            with torch.no_grad():
                for i in range(0, len(polar), batch):
                    x = torch.from_numpy(np.ascontiguousarray(polar[i:i + batch], np.float32))
                    d = torch.from_numpy(log_diameter(diameter_px[i:i + batch]))
                    out.append(torch.sigmoid(self(x, d)).numpy())
        finally:
            torch.set_num_threads(previous)
        return np.concatenate(out) if out else np.zeros(0, np.float32)


def log_diameter(diameter_px: np.ndarray) -> np.ndarray:
    """The network's size input: log(D / 8 px), float32."""
    return np.log(np.asarray(diameter_px, float) / 8.0).astype(np.float32)


class ScorerEnsemble:
    """Several :class:`RimScorer` of one shape whose probabilities are averaged (e.g. one per longitude
    fold of the training data); ``score`` and ``config`` as for a single scorer."""

    def __init__(self, members: list[RimScorer]) -> None:
        if not members or len({m.config for m in members}) != 1:
            raise ValueError("members: expected one or more scorers of one ScorerConfig")
        self.members = list(members)
        self.config = members[0].config

    def score(self, polar: np.ndarray, diameter_px: np.ndarray, batch: int = 256, threads: int = 1) -> np.ndarray:
        """Mean of the members' :meth:`RimScorer.score` probabilities (k,)."""
        return np.mean([m.score(polar, diameter_px, batch, threads) for m in self.members], axis=0)


def save_scorer(model: RimScorer | ScorerEnsemble, path: Path, info: dict) -> None:
    """Write the state dict(s), the :class:`ScorerConfig` and ``info`` (training provenance) to ``path``
    (atomically; serialised in memory first, so the archive does not embed the temporary file's random name)."""
    from catalog.atomic import atomic_path
    members = model.members if isinstance(model, ScorerEnsemble) else [model]
    buffer = io.BytesIO()
    torch.save({"state_dicts": [m.state_dict() for m in members], "config": asdict(model.config),
                "info": json.loads(json.dumps(info))}, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


def scorer_info(path: Path) -> dict:
    """The training provenance saved with the scorer at ``path`` (``info`` of :func:`save_scorer`)."""
    return torch.load(Path(path), map_location="cpu", weights_only=True)["info"]


@functools.lru_cache(maxsize=2)
def load_scorer(path: Path) -> RimScorer | ScorerEnsemble:
    """The scorer saved at ``path`` (cached): a :class:`RimScorer`, or a :class:`ScorerEnsemble` when the
    file holds several members; ``FileNotFoundError`` naming the file when it is missing."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: global-DEM rim scorer weights not found "
                                "(python -m catalog.detect.global_dem_train rebuilds them)")
    bundle = torch.load(path, map_location="cpu", weights_only=True)
    config = ScorerConfig(**bundle["config"])
    states = bundle["state_dicts"] if "state_dicts" in bundle else [bundle["state_dict"]]  # single-model files
    members = []
    for state in states:
        member = RimScorer(config)
        member.load_state_dict(state)
        members.append(member.eval())
    return members[0] if len(members) == 1 else ScorerEnsemble(members)
