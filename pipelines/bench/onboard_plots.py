"""Figure of the onboard KPP table (PNG): detection probability against near-rim range, per crater diameter.

``python -m pipelines.bench.onboard_plots OUT.png LABEL=KPP.json [LABEL=KPP.json ...]`` draws several runs of
``make bench-onboard`` (e.g. two lidar beam patterns) in one figure, one line style per run; ``make bench-onboard``
itself writes ``onboard_kpp.png`` beside its JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from pipelines.figures import save_png  # noqa: E402

#: Pd targets of issue 7 for 5-10 m craters within 15 m, per sensor
PD_TARGET = {"lidar": 0.9, "stereo": 0.7}
_LINESTYLES = ("-", "--", ":", "-.")


def _cells(kpp_sensor: dict[str, Any]) -> dict[float, list[tuple[float, dict[str, Any]]]]:
    """{diameter m: [(near-rim range m, cell summary), ...] sorted by range} of one sensor's KPP cells."""
    out: dict[float, list[tuple[float, dict[str, Any]]]] = {}
    for key, cell in kpp_sensor["cells"].items():
        d, r = (float(part.split("=")[1]) for part in key.split(","))
        out.setdefault(d, []).append((r, cell))
    return {d: sorted(v, key=lambda rc: rc[0]) for d, v in sorted(out.items())}


def plot_kpp(runs: dict[str, dict[str, Any]], out: Path) -> None:
    """Pd vs near-rim range (m), one colour per crater diameter, one line style per run; a row per sensor, blind
    and prior-guided side by side, the sensor's Pd target drawn over the ranges it applies to (<= 15 m).

    ``runs``: {label: the ``kpp`` section of a ``make bench-onboard`` JSON}; "" for a single unlabelled run."""
    sensors = [s for s in ("lidar", "stereo") if any(s in kpp for kpp in runs.values())]
    if not sensors:
        raise ValueError("plot_kpp: no lidar or stereo KPP results to draw")
    fig, axes = plt.subplots(len(sensors), 2, figsize=(12, 3.6 * len(sensors)), squeeze=False, sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, sensor in enumerate(sensors):
        for col, (mode, title) in enumerate(((None, "blind"), ("guided", "prior-guided"))):
            ax = axes[row][col]
            for k, (label, kpp) in enumerate(runs.items()):
                if sensor not in kpp:
                    continue
                for j, (diameter, cells) in enumerate(_cells(kpp[sensor]).items()):
                    pd = [(c if mode is None else c[mode])["pd"] for _, c in cells]
                    name = f"D {diameter:g} m" + (f", {label}" if label else "")
                    ax.plot([r for r, _ in cells], pd, _LINESTYLES[k % len(_LINESTYLES)], marker="o", ms=3,
                            color=colours[j % len(colours)], label=name)
            ax.hlines(PD_TARGET[sensor], 5.0, 15.0, colors="k", linestyles="--", linewidth=1,
                      label=f"target {PD_TARGET[sensor]:g} (5-10 m craters)")
            ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel("near-rim range (m)")
            ax.set_title(f"{sensor}, {title}")
            ax.grid(alpha=0.3)
        axes[row][0].set_ylabel("detection probability")
        axes[row][1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    save_png(fig, out)


def main(argv: list[str] | None = None) -> int:
    """CLI: draw the named KPP JSON files into one PNG."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.bench.onboard_plots",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("runs", nargs="+", help="LABEL=path of a make bench-onboard JSON")
    args = parser.parse_args(argv)
    runs = {}
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep:
            print(f"error: {item!r}: expected LABEL=PATH", file=sys.stderr)
            return 2
        try:
            runs[label] = json.loads(Path(path).read_text(encoding="utf-8"))["kpp"]
        except (OSError, ValueError, KeyError) as exc:
            print(f"error: {path}: not a make bench-onboard JSON ({exc})", file=sys.stderr)
            return 2
    plot_kpp(runs, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
