"""Real LRO NAC training tiles (``lro_nac_ce4/train``): images, labels and the fixed validation split.

Labels are ``ID X Y W H C_X CY`` (comma- or tab-separated, pixels): box top-left ``X, Y`` and box
width ``W`` = crater diameter. Centres here are ``X + W / 2, Y + H / 2`` in the pixel-index frame
(pixel ``i`` spans ``[i - 0.5, i + 0.5]``), the frame every detector output uses.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from catalog.detect.cnn.sources import Source

DEFAULT_NAC_DIR = Path(__file__).resolve().parents[4] / "shared" / "data" / "lro_nac_ce4" / "train"

# Held out from training, used for validation metrics and confidence calibration (chosen by name:
# one tile from each of the two labelling styles of the dataset).
VALIDATION_TILES: tuple[str, ...] = ("M1229577647_mosaic_train_small", "M180000082_mosaic_train_small")


def read_nac_labels(path: str | Path) -> np.ndarray:
    """Crater circles ``(k, 3)`` = ``col_px, row_px, diameter_px`` from one NAC label file."""
    path = Path(path)
    try:
        table = pd.read_csv(path, sep=None, engine="python")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{path}: unreadable label file ({exc})") from exc
    missing = {"X", "Y", "W", "H"} - set(table.columns)
    if missing:
        raise ValueError(f"{path}: label file lacks columns {sorted(missing)}")
    x, y, w, h = (table[c].to_numpy(float) for c in ("X", "Y", "W", "H"))
    return np.column_stack([x + w / 2.0, y + h / 2.0, w]).astype(np.float32)


def read_nac_image(path: str | Path) -> np.ndarray:
    """One NAC tile as a float32 array scaled to [0, 1] (uint8 DN / 255)."""
    path = Path(path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 2:
        raise ValueError(f"{path}: not a single-band image")
    return image.astype(np.float32) / float(np.iinfo(image.dtype).max)


def nac_tile_names(directory: str | Path) -> list[str]:
    """Stems of the labelled tiles in ``directory`` (a PNG with a ``.txt`` label file), sorted."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: NAC tile directory not found")
    return sorted(p.stem for p in directory.glob("*.png") if p.with_suffix(".txt").is_file())


def load_nac_sources(directory: str | Path, names: list[str] | tuple[str, ...]) -> list[Source]:
    """The named NAC tiles of ``directory`` as training/validation :class:`Source` objects."""
    directory = Path(directory)
    return [Source(name=name, image=read_nac_image(directory / f"{name}.png"),
                   craters=read_nac_labels(directory / f"{name}.txt"), kind="nac")
            for name in names]
