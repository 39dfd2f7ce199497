"""Pictures of the simulator's products for the docs (``python -m sim.gallery --out docs/img``).

Writes ``sim_descent.png`` (descent frames from the top to the bottom of the descent), ``sim_stereo.png``
(a rectified stereo pair approaching a crater) and ``sim_lidar.png`` (a lidar scan, top view, coloured by height).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from catalog.atomic import atomic_path  # noqa: E402
from onboard.geometry import Pose  # noqa: E402
from sim.descent import DescentConfig, DescentRenderer, descent_trajectory  # noqa: E402
from sim.rover import LidarConfig, StereoConfig, lidar_scan, stereo_pair  # noqa: E402
from sim.terrain import TerrainConfig, add_crater, make_terrain  # noqa: E402


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Render the gallery of one 600 m site (seed ``--seed``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/img")
    parser.add_argument("--seed", type=int, default=1000)
    args = parser.parse_args(argv)
    out = Path(args.out)
    terrain = make_terrain(TerrainConfig(size_m=600.0, res_m=0.2), seed=args.seed)
    sun = (135.0, 60.0)

    config = DescentConfig(n_frames=40)
    frames = descent_trajectory(terrain, config, seed=args.seed)
    renderer = DescentRenderer(terrain, *sun, config)
    fig, axes = plt.subplots(1, 4, figsize=(20, 5.4))
    for ax, k in zip(axes, (0, 15, 30, 39)):
        ax.imshow(renderer.render(frames[k], seed=k), cmap="gray", vmin=0, vmax=255)
        ax.set_title(f"{frames[k].name}: {frames[k].altitude_m:.0f} m, GSD "
                     f"{frames[k].altitude_m / config.focal_px * 100:.0f} cm")
        ax.axis("off")
    _save(fig, out / "sim_descent.png")

    add_crater(terrain, 40.0, 0.0, 12.0, degradation=0.1)
    pose = Pose(40.0 - 6.0 - 10.0, 0.0, 0.0)                 # 10 m from the rim, facing the crater
    left, right, _ = stereo_pair(terrain, pose, StereoConfig(), *sun, seed=args.seed)
    fig, axes = plt.subplots(1, 2, figsize=(16, 6))
    for ax, img, name in zip(axes, (left, right), ("left", "right")):
        ax.imshow(img, cmap="gray", vmin=0, vmax=255)
        ax.set_title(f"{name} (PCAM-like, 1176 x 864, 12 m crater 10 m ahead)")
        ax.axis("off")
    _save(fig, out / "sim_stereo.png")

    pts = lidar_scan(terrain, pose, LidarConfig(), seed=args.seed)
    fig, ax = plt.subplots(figsize=(8, 8))
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.3, cmap="viridis", vmin=-2.0, vmax=1.0)
    ax.set(xlim=(-40, 40), ylim=(-40, 40), aspect="equal", xlabel="x forward (m)", ylabel="y left (m)",
           title=f"HDL-32E-like scan, rover frame, {len(pts)} points; 12 m crater at x = 16 m")
    fig.colorbar(sc, ax=ax, label="z (m, ground under the rover = 0)")
    _save(fig, out / "sim_lidar.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
