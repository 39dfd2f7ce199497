"""Localization benchmark (issue 2): the seed paper's Monte Carlo environment and harder scenarios.

    python -m pipelines.bench.loc [--quick] [--only SCENARIO ...] [--out build/bench/loc.json] [--seed0 1000]
                                  [--jobs N]

Prints a table (final error median / p95 / max, heading p95, NEES, error / CRB, dead reckoning, ms per step) and
the issue's targets, writes JSON and PNG figures under build/bench/. Reported seeds start at 1000; the estimators
were tuned on seeds 0-99 only.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from catalog.atomic import write_text_atomic
from onboard import ParametricLocalizer, ParticleFilter, Pose
from pipelines.bench import loc_plots
from pipelines.bench.loc_run import ESTIMATORS, Run, run_once, summarize
from pipelines.bench.loc_world import (GYRO_DRIFT_RAD_PER_M, World, WorldConfig, density_from_count, detect,
                                      make_world, read_scc)

log = logging.getLogger("bench.loc")
REPO = Path(__file__).resolve().parents[2]
COUNTS = REPO.parent / "shared" / "data" / "crater_counts"

PAPER = WorldConfig()
HARD_SENSOR = dict(p_detect=0.8, false_per_step=1.0, catalog_sigma_m=1.0, heading_per_m=GYRO_DRIFT_RAD_PER_M)


@dataclass(frozen=True)
class Scenario:
    """A named world with its number of runs and the estimator's particle count.

    ``protocol_runs``: also summarise the first this many runs on their own (the seed paper's n = 50), as
    ``<name>_n<protocol_runs>``; the scenario's own figures use all ``n_runs``.
    """

    name: str
    world: WorldConfig
    n_runs: int
    note: str
    n_particles: int = 5000
    protocol_runs: int = 0


def real_density_world(scc: str, area_side_m: float = 400.0) -> tuple[WorldConfig, str] | None:
    """World with the density and size-frequency slope of a real count (D >= 2 m), hard sensor; None if absent."""
    path = COUNTS / scc
    if not path.is_file():
        return None
    area, diam = read_scc(path)
    rho, slope = density_from_count(area, diam, d_min_m=2.0)
    n = int(round(rho * area_side_m**2))
    return (replace(PAPER, n_craters=n, alpha=slope, d_max_m=30.0, **HARD_SENSOR),
            f"{scc}: {rho * 1e6:.0f} craters/km^2 >= 2 m, cumulative slope {slope:.2f}")


def scenarios(quick: bool) -> list[Scenario]:
    """The benchmark's scenarios; ``quick`` shrinks runs and traverses to a smoke test."""
    s = [Scenario("paper", PAPER, 200, "seed paper: 400 m tile, 100 craters, sigma 3 m / 1 m, 2 % odometry",
                  protocol_runs=50),
         Scenario("paper_gyro", replace(PAPER, heading_per_m=GYRO_DRIFT_RAD_PER_M), 50,
                  "paper + 0.0005 rad/m heading drift"),
         Scenario("paper_mask25", replace(PAPER, catalog_missing=0.25), 50, "paper, 25 % of craters not in catalog"),
         Scenario("paper_mask50", replace(PAPER, catalog_missing=0.5), 50, "paper, 50 % of craters not in catalog"),
         Scenario("hard", replace(PAPER, catalog_missing=0.5, **HARD_SENSOR), 50,
                  "50 % missing, Pd 0.8, 1 false det/step, 1 m catalog error"),
         Scenario("prior30", replace(PAPER, prior_sigma=(30.0, 30.0, 10.0)), 50, "paper, prior 30 m / 10 deg"),
         Scenario("prior150_1km", replace(PAPER, size_m=1000.0, n_craters=625, length_m=200.0,
                                          prior_sigma=(150.0, 150.0, 10.0)), 50,
                  "1 km tile, paper density, prior 150 m / 10 deg"),
         Scenario("traverse5km", replace(PAPER, size_m=2000.0, n_craters=2500, length_m=5000.0,
                                         heading_per_m=GYRO_DRIFT_RAD_PER_M), 5,
                  "5 km drive on a 2 km tile, paper density, heading drift")]
    for scc, tag in (("CE-6 8-km vicinity.scc", "ce6"), ("c7.scc", "ce5_c7"), ("c2.scc", "ce5_c2")):
        real = real_density_world(scc)
        if real is not None:
            s.append(Scenario(f"real_{tag}", real[0], 20, f"real density {real[1]}, hard sensor"))
    if quick:
        s = [replace(x, n_runs=2, protocol_runs=0, world=replace(x.world, length_m=min(x.world.length_m, 60.0)))
             for x in s if x.name in ("paper", "hard", "prior30")]
    return s


def _run_indexed(sc: Scenario, seed0: int, i: int) -> Run:
    """Run ``i`` of scenario ``sc`` on one thread (the first keeps particle snapshots for the figure)."""
    with threadpool_limits(1):
        return run_once(sc.world, seed0 + i, sc.n_particles, snapshot_every=15 if i == 0 else 0)


def run_many(sc: Scenario, seed0: int, jobs: int) -> list[Run]:
    """The ``sc.n_runs`` runs of a scenario (seeds ``seed0 + i``), in ``jobs`` worker processes when > 1; the
    results do not depend on ``jobs``."""
    if jobs <= 1:
        return [_run_indexed(sc, seed0, i) for i in range(sc.n_runs)]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(partial(_run_indexed, sc, seed0), range(sc.n_runs)))


def speed(n_particles: int = 10_000, n_det: int = 20, reps: int = 200, seed: int = 0) -> dict:
    """Median ms of PF predict+update+estimate and of one parametric update with ``n_det`` detections.

    The ``*_ms_median`` figures are thread CPU time (what one core spends; the shared machine's wall clock also
    counts time waiting for a core), the ``*_wall_ms_median`` ones wall-clock time.
    """
    cfg = replace(PAPER, n_craters=650)  # ~20 craters within 40 m
    world = make_world(cfg, seed)
    rng = np.random.default_rng(seed)
    pose = Pose(0.0, 0.0, 0.3)
    dets = []
    while len(dets) < reps:
        d, _ = detect(world, pose, rng)
        if len(d) >= n_det:
            dets.append(d[:n_det])
    sig = (1.0, 1.0, np.deg2rad(1.0))
    pf = ParticleFilter(world.catalog, pose, sig, n_particles=n_particles, seed=seed)
    gm = ParametricLocalizer(world.catalog, pose, sig)
    t = {"pf_cpu": [], "pf_wall": [], "gm_cpu": [], "gm_wall": []}
    for d in dets:
        c0, w0 = time.thread_time(), time.perf_counter()
        pf.predict(0.0, 0.0, 0.0)
        pf.update(d)
        pf.estimate()
        c1, w1 = time.thread_time(), time.perf_counter()
        gm.update(d)
        t["pf_cpu"].append(c1 - c0)
        t["pf_wall"].append(w1 - w0)
        t["gm_cpu"].append(time.thread_time() - c1)
        t["gm_wall"].append(time.perf_counter() - w1)
    ms = {k: 1e3 * float(np.median(v)) for k, v in t.items()}
    return {"n_particles": n_particles, "n_detections": n_det, "reps": reps,
            "pf_step_ms_median": ms["pf_cpu"], "gm_update_ms_median": ms["gm_cpu"],
            "pf_step_wall_ms_median": ms["pf_wall"], "gm_update_wall_ms_median": ms["gm_wall"]}


def targets(res: dict, spd: dict) -> list[dict]:
    """The issue's targets, each with the measured value and whether it is met."""
    sc = res["scenarios"]

    def t(name: str, value: float, ok: bool) -> dict:
        return {"target": name, "value": round(float(value), 3), "met": bool(ok)}

    out = []
    if "paper_n50" in sc:
        p50 = sc["paper_n50"]["pf"]
        out += [t("paper, first 50 runs (paper protocol): PF median <= 0.45 m", p50["final_err_median_m"],
                  p50["final_err_median_m"] <= 0.45),
                t("paper, first 50 runs (paper protocol): PF heading p95 <= 1 deg", p50["heading_err_p95_deg"],
                  p50["heading_err_p95_deg"] <= 1)]
    if "paper" in sc:
        p = sc["paper"]
        out += [t("paper PF median <= 0.45 m", p["pf"]["final_err_median_m"], p["pf"]["final_err_median_m"] <= 0.45),
                t("paper PF p95 <= 1.0 m", p["pf"]["final_err_p95_m"], p["pf"]["final_err_p95_m"] <= 1.0),
                t("paper PF heading p95 <= 1 deg", p["pf"]["heading_err_p95_deg"], p["pf"]["heading_err_p95_deg"] <= 1),
                t("paper GM median <= 1.0 m", p["gm"]["final_err_median_m"], p["gm"]["final_err_median_m"] <= 1.0)]
        for k in ESTIMATORS:
            out.append(t(f"paper {k.upper()} mean NEES in [1, 3.5]", p[k]["nees_mean"], 1 <= p[k]["nees_mean"] <= 3.5))
    if "hard" in sc:
        h = sc["hard"]["pf"]
        out += [t("hard PF median <= 1.0 m", h["final_err_median_m"], h["final_err_median_m"] <= 1.0),
                t("hard PF max <= 5 m", h["final_err_max_m"], h["final_err_max_m"] <= 5.0)]
    if "prior30" in sc:
        c = sc["prior30"]["pf"]["converged_fraction"]
        out.append(t("prior 30 m: PF converges (tracking, final error < 2 m) in every run", c, c == 1.0))
    if "prior150_1km" in sc:
        for key in ("err_lt_1m_at_150m_fraction", "reached_1m_within_150m_fraction"):
            v = sc["prior150_1km"]["pf"][key]
            out.append(t(f"prior 150 m: PF {key} >= 0.95", v, v >= 0.95))
    out += [t("PF 10k particles, 20 det: step <= 10 ms", spd["pf_step_ms_median"], spd["pf_step_ms_median"] <= 10),
            t("GM update <= 3 ms", spd["gm_update_ms_median"], spd["gm_update_ms_median"] <= 3)]
    return out


def print_table(res: dict, tgt: list[dict]) -> None:
    """The summary table and the targets, to stdout."""
    head = (f"{'scenario':<14}{'est':>4}{'runs':>5}{'med m':>8}{'p95 m':>8}{'max m':>8}{'hdg95':>7}{'NEES':>7}"
            f"{'/CRB':>6}{'conv':>6}{'DR m':>8}{'ms':>7}")
    print(head)
    print("-" * len(head))
    for name, s in res["scenarios"].items():
        for k in ESTIMATORS:
            e = s[k]
            print(f"{name:<14}{k:>4}{s['n_runs']:>5}{e['final_err_median_m']:>8.2f}{e['final_err_p95_m']:>8.2f}"
                  f"{e['final_err_max_m']:>8.2f}{e['heading_err_p95_deg']:>7.2f}{e['nees_mean']:>7.2f}"
                  f"{e['err_over_crb_median']:>6.2f}{e['converged_fraction']:>6.2f}"
                  f"{s['dead_reckoning_final_median_m']:>8.2f}{e['ms_per_step_median']:>7.2f}")
    print("\nagainst the posterior CRB (what an estimator attaining the bound would score; 95 % CI of the PF median):")
    for name, s in res["scenarios"].items():
        ci = s["pf"]["final_err_median_ci95_m"]
        print(f"  {name:<14} bound median {s['crb_expected_median_m']:.3f} m, bound heading p95 "
              f"{s['crb_expected_heading_p95_deg']:.2f} deg; PF median {s['pf']['final_err_median_m']:.3f} m "
              f"[{ci[0]:.3f}, {ci[1]:.3f}]")
    sp = res["speed"]
    print(f"\nspeed (1 thread, CPU time; wall in brackets): PF {sp['n_particles']} particles + "
          f"{sp['n_detections']} detections: {sp['pf_step_ms_median']:.2f} ({sp['pf_step_wall_ms_median']:.2f}) "
          f"ms/step; parametric update {sp['gm_update_ms_median']:.2f} ({sp['gm_update_wall_ms_median']:.2f}) ms")
    print("\ntargets:")
    for x in tgt:
        print(f"  [{'x' if x['met'] else ' '}] {x['target']}: {x['value']}")


def main(argv: list[str] | None = None) -> int:
    """Run the localizer benchmark, print its table and write the JSON and PNGs; returns an exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 scenarios, 2 runs, 60 m traverses")
    ap.add_argument("--out", type=Path, default=REPO / "build" / "bench" / "loc.json")
    ap.add_argument("--only", nargs="+", metavar="SCENARIO", help="run only these scenarios (names as in the table)")
    ap.add_argument("--seed0", type=int, default=1000, help="first seed (tuning used seeds 0-99)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="worker processes for the Monte Carlo runs (results do not depend on it; the speed "
                         "figures are always measured in this process)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr)
    logging.getLogger("onboard").setLevel(logging.WARNING)
    res: dict = {"seed0": args.seed0, "quick": args.quick, "scenarios": {}, "configs": {}}
    fig_dir = args.out.parent
    t_start = time.time()
    with threadpool_limits(1):
        for sc in scenarios(args.quick):
            if args.only and sc.name not in args.only:
                continue
            t0 = time.time()
            runs = run_many(sc, args.seed0, args.jobs)
            res["scenarios"][sc.name] = summarize(runs, sc.world)
            res["configs"][sc.name] = {"note": sc.note, "n_particles": sc.n_particles, **asdict(sc.world)}
            if 0 < sc.protocol_runs < len(runs):
                res["scenarios"][f"{sc.name}_n{sc.protocol_runs}"] = summarize(runs[:sc.protocol_runs], sc.world)
            log.info("%s: %d runs in %.0f s", sc.name, sc.n_runs, time.time() - t0)
            if sc.name in ("paper", "hard", "prior150_1km"):
                loc_plots.error_vs_distance(runs, sc.note, fig_dir / f"loc_error_{sc.name}.png")
                world: World = make_world(sc.world, args.seed0)
                loc_plots.traverse_with_particles(runs[0], world, f"{sc.name}: seed {args.seed0}",
                                                  fig_dir / f"loc_traverse_{sc.name}.png")
        res["speed"] = speed(reps=20 if args.quick else 200)
    res["targets"] = targets(res, res["speed"])
    res["wall_s"] = round(time.time() - t_start, 1)
    write_text_atomic(args.out, json.dumps(res, indent=1))
    print_table(res, res["targets"])
    print(f"\nwrote {args.out} ({res['wall_s']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
