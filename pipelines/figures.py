"""Saving matplotlib figures as PNG files for the pipelines' and benchmarks' reports."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend chosen first)

from catalog.atomic import atomic_path  # noqa: E402


def save_png(fig: plt.Figure, path: Path, dpi: float = 110) -> None:
    """Write ``fig`` to ``path`` as a PNG of ``dpi`` dots per inch, atomically (temp file + rename), and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
