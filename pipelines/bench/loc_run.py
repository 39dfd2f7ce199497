"""Monte Carlo runs of the localization benchmark: one traverse per seed, PF + parametric + dead reckoning."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from onboard import ParametricLocalizer, ParticleFilter, Pose
from onboard.crb import PosteriorCRB
from onboard.geometry import compose, wrap_angle
from onboard.parametric import ParametricConfig
from onboard.particle_filter import PFConfig
from pipelines.bench.loc_world import WorldConfig, detect, make_traverse, make_world, odometry

ESTIMATORS = ("pf", "gm")


@dataclass
class Track:
    """Per-step record of one estimator on one run (step i = after the i-th odometry increment and update)."""

    err_m: list[float] = field(default_factory=list)
    heading_err_deg: list[float] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    tracking: list[bool] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class Run:
    """One Monte Carlo run: truth, per-estimator tracks, dead reckoning and the posterior CRB."""

    seed: int
    distance_m: np.ndarray
    tracks: dict[str, Track]
    dr_err_m: np.ndarray
    crb_m: np.ndarray
    crb_cov_final: np.ndarray
    truth_xy: np.ndarray
    dr_xy: np.ndarray
    snapshots: list[tuple[int, np.ndarray]]


def _record(track: Track, est, truth: Pose, ms: float) -> None:
    d = np.array([est.pose.x - truth.x, est.pose.y - truth.y])
    track.err_m.append(float(np.hypot(*d)))
    track.heading_err_deg.append(float(np.rad2deg(abs(wrap_angle(est.pose.heading - truth.heading)))))
    track.nees.append(float(d @ np.linalg.solve(est.cov[:2, :2], d)))
    track.tracking.append(est.status == "tracking")
    track.ms.append(ms)
    track.xy.append((est.pose.x, est.pose.y))


def run_once(cfg: WorldConfig, seed: int, n_particles: int, snapshot_every: int = 0) -> Run:
    """Drive one random traverse of world ``cfg`` with ``seed``; ``snapshot_every`` > 0 keeps PF particle clouds."""
    world = make_world(cfg, seed)
    poses = make_traverse(cfg, seed)
    rng = np.random.default_rng(seed + 104_729)
    odo = odometry(poses, cfg, rng)
    sig = np.array(cfg.prior_sigma_rad)
    prior = Pose.from_array(poses[0].as_array() + rng.standard_normal(3) * sig)
    drift = cfg.heading_per_m  # the estimators know the world's odometry error model
    est = {"pf": ParticleFilter(world.catalog, prior, tuple(sig), n_particles=n_particles,
                                odometry_noise=cfg.translation_rel, seed=seed,
                                config=PFConfig(heading_noise_per_m=drift)),
           "gm": ParametricLocalizer(world.catalog, prior, tuple(sig), odometry_noise=cfg.translation_rel,
                                     config=ParametricConfig(heading_noise_per_m=drift))}
    tracks = {k: Track() for k in ESTIMATORS}
    bound = PosteriorCRB(np.diag(sig**2), cfg.motion())
    dr = prior
    dr_err, dr_xy, crb_m, snaps = [], [], [], []
    sigma = np.hypot(cfg.pos_sigma_m, cfg.catalog_sigma_m)
    in_catalog = np.zeros(len(world.truth), dtype=bool)
    in_catalog[world.catalog.ids] = True
    for i, inc in enumerate(odo):
        truth = poses[i + 1]
        det, seen = detect(world, truth, rng)
        bound.predict(poses[i], *inc)
        bound.update(truth, world.truth[seen[in_catalog[seen]], :2], sigma)  # only craters the catalog has
        crb_m.append(float(np.sqrt(np.trace(bound.cov[:2, :2]))))
        dr = compose(dr, *inc)
        dr_err.append(float(np.hypot(dr.x - truth.x, dr.y - truth.y)))
        dr_xy.append((dr.x, dr.y))
        for name in ESTIMATORS:
            t0 = time.thread_time()  # CPU time of this thread: the shared machine's wall clock includes waiting
            est[name].predict(*inc)
            est[name].update(det)
            e = est[name].estimate()
            _record(tracks[name], e, truth, 1e3 * (time.thread_time() - t0))
        if snapshot_every and i % snapshot_every == 0 and not est["pf"].searching:
            snaps.append((i, est["pf"].particles[:: max(1, n_particles // 1000), :2].copy()))
    return Run(seed, cfg.step_m * np.arange(1, len(odo) + 1), tracks, np.array(dr_err), np.array(crb_m),
               bound.cov.copy(), np.array([[p.x, p.y] for p in poses[1:]]), np.array(dr_xy), snaps)


def bound_quantiles(runs: list[Run], samples_per_run: int = 2000, seed: int = 0) -> dict:
    """What an estimator attaining the posterior CRB would score: median final position error (m) and p95
    heading error (deg), from errors drawn from each run's final bound covariance and pooled over the runs."""
    rng = np.random.default_rng(seed)
    pos, hdg = [], []
    for r in runs:
        e = rng.multivariate_normal(np.zeros(3), r.crb_cov_final, samples_per_run)
        pos.append(np.hypot(e[:, 0], e[:, 1]))
        hdg.append(np.rad2deg(np.abs(e[:, 2])))
    return {"crb_expected_median_m": float(np.median(np.concatenate(pos))),
            "crb_expected_heading_p95_deg": float(np.percentile(np.concatenate(hdg), 95))}


def median_ci95(values: np.ndarray, n_boot: int = 2000, seed: int = 0) -> list[float]:
    """Bootstrap 95 % interval of the median of ``values`` (the run-to-run spread of a Monte Carlo median)."""
    rng = np.random.default_rng(seed)
    boot = np.median(rng.choice(values, (n_boot, len(values))), axis=1)
    return [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]


def summarize(runs: list[Run], cfg: WorldConfig, burn_in_m: float = 50.0, at_m: float = 150.0,
              converged_m: float = 2.0) -> dict:
    """Scenario metrics per estimator (final error median/p95/max, heading p95, NEES, CRB ratio, timing).

    NEES: mean over the steps after ``burn_in_m`` of driving with status "tracking". ``at_m``: distance at which
    the wide-prior metrics are read. ``converged_m``: final error (m) under which a tracking run has converged.
    The ``crb_expected_*`` figures are what an estimator attaining the bound would score (``bound_quantiles``).
    """
    out: dict = {"n_runs": len(runs), "dead_reckoning_final_median_m": float(np.median([r.dr_err_m[-1] for r in runs])),
                 "crb_final_median_m": float(np.median([r.crb_m[-1] for r in runs])), **bound_quantiles(runs)}
    i_at = min(int(round(at_m / cfg.step_m)) - 1, len(runs[0].distance_m) - 1)
    for name in ESTIMATORS:
        tr = [r.tracks[name] for r in runs]
        final = np.array([t.err_m[-1] for t in tr])
        nees = np.concatenate([np.array(t.nees)[(r.distance_m > burn_in_m) & np.array(t.tracking)]
                               for t, r in zip(tr, runs)] + [np.zeros(0)])
        first_ok = [next((d for d, e, ok in zip(r.distance_m, t.err_m, t.tracking) if ok and e < 1.0), np.inf)
                    for t, r in zip(tr, runs)]
        ms = np.concatenate([t.ms for t in tr])
        out[name] = {
            "final_err_median_m": float(np.median(final)),
            "final_err_median_ci95_m": median_ci95(final),
            "final_err_p95_m": float(np.percentile(final, 95)),
            "final_err_max_m": float(final.max()),
            "heading_err_p95_deg": float(np.percentile([t.heading_err_deg[-1] for t in tr], 95)),
            "nees_mean": float(nees.mean()) if len(nees) else float("nan"),
            "err_over_crb_median": float(np.median(final / np.array([r.crb_m[-1] for r in runs]))),
            "final_tracking_fraction": float(np.mean([t.tracking[-1] for t in tr])),
            # converged = found the right basin: tracking at the end, final error < converged_m
            "converged_fraction": float(np.mean((final < converged_m) & np.array([t.tracking[-1] for t in tr]))),
            f"err_lt_1m_at_{at_m:.0f}m_fraction": float(np.mean([t.err_m[i_at] < 1.0 for t in tr])),
            f"reached_1m_within_{at_m:.0f}m_fraction": float(np.mean(np.array(first_ok) <= at_m)),
            "ms_per_step_median": float(np.median(ms)),
            "ms_per_step_mean": float(ms.mean()),
        }
    return out
