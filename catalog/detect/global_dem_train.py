"""``python -m catalog.detect.global_dem_train``: train the global-DEM rim scorer on LOLA LDEM_4 vs Head 2010.

Hypotheses come from :func:`catalog.detect.global_dem.candidate_circles` on the whole (wrap-padded)
grid; those centred in the training longitudes with |lat| <= ``max_abs_lat`` are labelled positive
when they match any Head et al. (2010) crater under the project's rule (centre <= 0.25 D, |dD| <=
0.25 D, floors 1.5 px, on the sphere), negative otherwise; several hypotheses may match one crater.
Only the eastern hemisphere has a catalog, and the default trains on 0-90 E so that 90-180 E stays
a held-out check (the western hemisphere is the acceptance hold-out). Augmentation: random ray
rotation and mirror. Everything random draws from ``--seed``.

Reproduce the shipped weights (about 10-20 min on the shared 2-core machine, depending on load; ``--members 2``
trains the two-fold members that ``global_dem_eval --twofold`` scores)::

    python -m catalog.detect.global_dem_train --lola ../shared/data/lola --out models/lola_rim_scorer
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from catalog.atomic import write_text_atomic
from catalog.detect.classical_dem import fill_nodata
from catalog.detect.eval_sets import lola_scene
from catalog.detect.global_dem import (
    GlobalDemConfig,
    candidate_circles,
    _row_scale,
    polar_profiles,
    prepare_global_height,
)
from catalog.detect.global_dem_model import (
    RimScorer,
    ScorerConfig,
    ScorerEnsemble,
    log_diameter,
    save_scorer,
)
from catalog.detect.grid import MIN_X_SCALE, PixelGrid
from catalog.detect.matching import MatchConfig
from catalog.detect.scale_space import pyramid

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class JitterConfig:
    """Extra training circles drawn around every catalogued crater (labelled by the matching rule like
    the detector's hypotheses), so the scorer sees each crater, faint ones included, at many offsets and
    sizes, with hard negatives just outside the rule.

    per_crater: circles per crater (16). max_offset: centre offset up to this x D on the ground, uniform
        over the disc (0.35). scale_range: diameter factor, log-uniform (0.65-1.5; the rule accepts
        0.75-1.25). min_truth_px / max_abs_lat: craters used (D >= 5 px, |lat| <= 62). seed: RNG seed (0).
    """

    per_crater: int = 16
    max_offset: float = 0.35
    scale_range: tuple[float, float] = (0.65, 1.5)
    min_truth_px: float = 5.0
    max_abs_lat: float = 62.0
    seed: int = 0


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (epochs etc. chosen with 0-60 E for training and 60-90 E for validation; the
    relief channel of the scorer with 0-45 / 45-90 E two-fold, see :class:`ScorerConfig`).

    train_lon / val_lon: longitude ranges (degrees E) of the training and (optional) validation hypotheses.
    members: :func:`train_ensemble` trains one scorer per this many equal longitude slices of ``train_lon``
        and averages them (1: one scorer on all of it, the shipped model; 2 = the 0-45 / 45-90 E folds,
        which ``global_dem_eval --twofold`` scores each on the half it did not see: the tuning
        measurement. Shipped as an ensemble, the two half-data members scored lower on 90-180 E than
        one scorer on all of 0-90 E, docs/benchmarks/lola.md).
    jitter: extra circles around the catalogued craters (:class:`JitterConfig`; None = none, the default:
        16 per crater left two-fold recall at precision >= 0.82 at 0.741 against 0.753 without).
    max_abs_lat: hypotheses beyond this latitude are not used (62; the scoring cut is 60).
    epochs / batch / lr / weight_decay: Adam schedule (20 / 256 / 2e-3 / 1e-4).
    pos_weight_power: positives weigh (n_neg / n_pos) ** power in the BCE loss (0.5).
    seed: torch and numpy seed (0). threads: torch CPU threads (1; the machine is shared).
    scorer: network shape (:class:`ScorerConfig`).
    """

    train_lon: tuple[float, float] = (0.0, 90.0)
    val_lon: tuple[float, float] | None = None
    members: int = 1
    jitter: JitterConfig | None = None
    max_abs_lat: float = 62.0
    epochs: int = 20
    batch: int = 256
    lr: float = 2e-3
    weight_decay: float = 1e-4
    pos_weight_power: float = 0.5
    seed: int = 0
    threads: int = 1
    scorer: ScorerConfig = field(default_factory=ScorerConfig)


@dataclass(frozen=True)
class Hypotheses:
    """Circle hypotheses of the LOLA grid (k, 3: col, row, D px), their polar images, labels and lon/lat;
    ``augmented`` marks the jittered circles around catalogued craters (training only, never scored)."""

    circles: np.ndarray
    polar: np.ndarray
    label: np.ndarray
    lon_deg: np.ndarray
    lat_deg: np.ndarray
    augmented: np.ndarray | None = None

    def real(self) -> np.ndarray:
        """(k,) bool: detector hypotheses (not augmented)."""
        return np.ones(len(self.label), bool) if self.augmented is None else ~self.augmented


def lola_hypotheses(lola_dir: Path, config: GlobalDemConfig | None = None, pad_fraction: float = 0.125,
                    match: MatchConfig | None = None, jitter: JitterConfig | None = None) -> Hypotheses:
    """All hypotheses on LDEM_4 (heights in pixel units, polar rows blanked, date line wrap-padded, as
    the detection pipeline prepares global grids), labelled against the Head 2010 catalog (defaults: the
    detector's ``GlobalDemConfig()`` and the project's ``MatchConfig()``), followed by the ``jitter``
    circles around every catalogued crater when given (the training longitudes select which are used)."""
    config = config or GlobalDemConfig()
    match = match or MatchConfig()
    scene = lola_scene(lola_dir, (0.0, 180.0))
    grid = PixelGrid.build(scene.dem.shape, transform=scene.transform, crs=scene.crs)
    height, x_scale, pad = prepare_global_height(scene.dem, grid, pad_fraction)
    filled, valid = fill_nodata(height, "LDEM_4")
    levels = pyramid(filled, 12)
    circles = candidate_circles(levels, valid, config, x_scale, grid.resolution_m)
    circles[:, 0] -= pad
    circles = circles[(circles[:, 0] >= -0.5) & (circles[:, 0] < grid.shape[1] - 0.5)]
    n_real = len(circles)
    if jitter is not None:
        extra = jittered_circles(scene.truth, jitter, x_scale, grid.shape[1] / 360.0)
        circles = np.concatenate([circles, extra[extra[:, 2] >= config.scale_space.d_min_px]])
    padded = circles + np.array([pad, 0.0, 0.0])
    polar = polar_profiles(levels, padded, grid.resolution_m, x_scale, config.polar)
    px_per_deg = grid.shape[1] / 360.0
    lon = (circles[:, 0] + 0.5) / px_per_deg
    lat = 90.0 - (circles[:, 1] + 0.5) / px_per_deg
    label = _matches_any(scene.metric(circles), scene.metric(scene.truth), match)
    augmented = np.arange(len(circles)) >= n_real
    LOG.info("%d hypotheses (%d augmented), %d match a Head crater", len(circles), int(augmented.sum()),
             int(label.sum()))
    return Hypotheses(circles, polar, label, lon, lat, augmented)


def jittered_circles(truth: np.ndarray, config: JitterConfig, x_scale: np.ndarray | None,
                     px_per_deg: float) -> np.ndarray:
    """``config.per_crater`` random circles (col, row, D raster px) around each crater of ``truth`` (same
    frame) with D >= ``min_truth_px`` and |lat| <= ``max_abs_lat``; offsets are on the ground (columns
    divided by ``x_scale`` of the row)."""
    lat = 90.0 - (truth[:, 1] + 0.5) / px_per_deg
    rep = np.repeat(truth[(truth[:, 2] >= config.min_truth_px) & (np.abs(lat) <= config.max_abs_lat)],
                    config.per_crater, axis=0)
    rng = np.random.default_rng(config.seed)
    offset = config.max_offset * rep[:, 2] * np.sqrt(rng.random(len(rep)))
    angle = 2.0 * np.pi * rng.random(len(rep))
    scale = np.exp(rng.uniform(*np.log(config.scale_range), len(rep)))
    row = rep[:, 1] + offset * np.sin(angle)
    x_scale = None if x_scale is None else np.maximum(x_scale, MIN_X_SCALE)
    col = rep[:, 0] + offset * np.cos(angle) / _row_scale(x_scale, row)
    return np.column_stack([col, row, rep[:, 2] * scale])


def _matches_any(det: np.ndarray, truth: np.ndarray, match: MatchConfig) -> np.ndarray:
    """(k,) bool: the hypothesis matches some true crater (3-D centre + D, ground px) under the circle rule."""
    tree = cKDTree(truth[:, :3])
    out = np.zeros(len(det), bool)
    reach = np.maximum(det[:, 3] * match.tol / (1.0 - match.tol), match.floor_px) + 1e-9
    for k, near in enumerate(tree.query_ball_point(det[:, :3], reach)):
        if not near:
            continue
        t = truth[near]
        tol = np.maximum(match.tol * t[:, 3], match.floor_px)
        out[k] = bool(np.any((np.linalg.norm(t[:, :3] - det[k, :3], axis=1) <= tol)
                             & (np.abs(t[:, 3] - det[k, 3]) <= tol)))
    return out


def _select(h: Hypotheses, lon_range: tuple[float, float], max_abs_lat: float) -> np.ndarray:
    return (h.lon_deg >= lon_range[0]) & (h.lon_deg < lon_range[1]) & (np.abs(h.lat_deg) <= max_abs_lat)


def average_precision(score: np.ndarray, label: np.ndarray) -> float:
    """Mean precision at each positive, hypotheses ranked by decreasing score."""
    order = np.argsort(-score, kind="stable")
    hits = label[order]
    precision = np.cumsum(hits) / np.arange(1, hits.size + 1)
    return float(precision[hits].mean()) if hits.any() else float("nan")


def train_scorer(h: Hypotheses, config: TrainConfig = TrainConfig()) -> tuple[RimScorer, dict]:
    """Train a :class:`RimScorer` on the hypotheses in ``config.train_lon``; returns it and a history."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    train = np.flatnonzero(_select(h, config.train_lon, config.max_abs_lat))
    val = np.flatnonzero(_select(h, config.val_lon, config.max_abs_lat) & h.real()) if config.val_lon else np.zeros(0, int)
    if not h.label[train].any():
        raise ValueError(f"train_lon: no hypothesis in {config.train_lon} matches a catalogued crater")
    polar = torch.from_numpy(h.polar)
    label = torch.from_numpy(h.label.astype(np.float32))
    size = torch.from_numpy(log_diameter(h.circles[:, 2]))
    positive = h.label[train].mean()
    loss_fn = nn.BCEWithLogitsLoss(pos_weight=torch.tensor(((1 - positive) / positive) ** config.pos_weight_power))
    model = RimScorer(config.scorer)
    optimiser = torch.optim.Adam(model.parameters(), config.lr, weight_decay=config.weight_decay)
    history = []
    for epoch in range(config.epochs):
        start, total = time.perf_counter(), 0.0
        model.train()
        rng.shuffle(train)
        for i in range(0, train.size, config.batch):
            j = train[i:i + config.batch]
            x = torch.roll(polar[j], int(rng.integers(config.scorer.n_rays)), 1)
            if rng.random() < 0.5:
                x = torch.flip(x, [1])
            loss = loss_fn(model(x, size[j]), label[j])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * j.size
        record = {"epoch": epoch + 1, "loss": total / train.size, "seconds": round(time.perf_counter() - start, 1)}
        if val.size:
            record["val_ap"] = average_precision(model.score(h.polar[val], h.circles[val, 2]), h.label[val])
        history.append(record)
        LOG.info("epoch %s", record)
    info = {"n_train": int(train.size), "n_train_positive": int(h.label[train].sum()), "n_val": int(val.size),
            "history": history}
    return model, info


def member_lons(config: TrainConfig) -> list[tuple[float, float]]:
    """The training longitudes of each ensemble member: ``config.members`` equal slices of ``train_lon``."""
    edges = np.linspace(*config.train_lon, config.members + 1)
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]


def train_ensemble(h: Hypotheses, config: TrainConfig = TrainConfig()) -> tuple[ScorerEnsemble, dict]:
    """One :func:`train_scorer` per slice of :func:`member_lons` (same seed), averaged; ``info["members"]``
    holds each member's training longitudes and history."""
    members, infos = [], []
    for lon in member_lons(config):
        model, info = train_scorer(h, replace(config, train_lon=lon))
        members.append(model)
        infos.append({"train_lon": list(lon), **info})
    return ScorerEnsemble(members), {"members": infos}


def main(argv: list[str] | None = None) -> int:
    """Build the hypotheses, train, write ``OUT/lola_rim_scorer.pt`` and ``OUT/training.json``."""
    parser = argparse.ArgumentParser(prog="python -m catalog.detect.global_dem_train", description=__doc__.splitlines()[0])
    parser.add_argument("--lola", type=Path, default=Path("../shared/data/lola"), help="folder with LDEM_4.LBL + Head csv")
    parser.add_argument("--out", type=Path, default=Path("models/lola_rim_scorer"), help="output folder")
    parser.add_argument("--train-lon", type=float, nargs=2, default=TrainConfig.train_lon, metavar=("W", "E"))
    parser.add_argument("--val-lon", type=float, nargs=2, default=None, metavar=("W", "E"))
    parser.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    parser.add_argument("--seed", type=int, default=TrainConfig.seed)
    parser.add_argument("--members", type=int, default=TrainConfig.members,
                        help="ensemble members, one per equal slice of --train-lon (2 for --twofold evaluation)")
    parser.add_argument("--jitter", type=int, default=0,
                        help="extra circles per catalogued crater (JitterConfig; 0 = none, the shipped setting)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if not (args.lola / "LDEM_4.LBL").is_file():
        raise SystemExit(f"error: --lola: {args.lola / 'LDEM_4.LBL'} not found")
    config = TrainConfig(train_lon=tuple(args.train_lon), val_lon=tuple(args.val_lon) if args.val_lon else None,
                         epochs=args.epochs, seed=args.seed, members=args.members,
                         jitter=JitterConfig(per_crater=args.jitter) if args.jitter else None)
    start = time.perf_counter()
    hypotheses = lola_hypotheses(args.lola, jitter=config.jitter)
    model, info = train_ensemble(hypotheses, config)
    info.update({"config": asdict(config), "train_seconds": round(time.perf_counter() - start),
                 "data": "LOLA LDEM_4 (4 px/deg) vs Head et al. 2010 craters >= 20 km"})
    args.out.mkdir(parents=True, exist_ok=True)
    save_scorer(model, args.out / "lola_rim_scorer.pt", info)
    write_text_atomic(args.out / "training.json", json.dumps(info, indent=2) + "\n")
    print(json.dumps({"train_seconds": info["train_seconds"],
                      "members": [{k: m[k] for k in ("train_lon", "n_train", "n_train_positive")} for m in info["members"]]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
