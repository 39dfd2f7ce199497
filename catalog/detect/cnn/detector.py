"""Multi-scale crater detection with the trained network: pyramid, tiled inference, NMS, calibration."""
from __future__ import annotations

import functools
import json
import logging
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from catalog.detect.cnn.calibration import Calibration
from catalog.detect.cnn.inference_net import InferenceNet
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.postprocess import circle_nms, decode_peaks
from catalog.detect.cnn.preprocess import downsample, level_to_input_px, normalize
from catalog.detect.cnn.tta import SYMMETRY_SETS, Symmetry
from catalog.detect.label_styles import LABEL_STYLES

log = logging.getLogger(__name__)

COLUMNS = ("image_col_px", "image_row_px", "image_diameter_px", "confidence")
_ALIGN = 16  # network input sides must be multiples of this


@dataclass(frozen=True)
class InferenceConfig:
    """Pyramid and post-processing settings (stored in the model's ``config.json``).

    levels: pyramid levels, each a 2x box-downsample of the last (4: factors 1, 2, 4, 8, so craters up
        to ~380 px are seen at <= 48 px).
    min_diameter_px: smallest crater reported, input pixels (6).
    coarse_d_min_px: on levels after the first, only craters >= this many level pixels are kept (24);
        smaller ones are better seen on the finer level.
    level_d_max_px: on every level, only craters <= this many level pixels are kept (48).
    min_score: raw heatmap probability below which peaks are dropped before calibration (0.03).
    min_confidence: calibrated confidence below which detections are dropped (0.5).
    nms_iou: circle-IoU above which the lower-confidence detection is suppressed (0.4).
    flip_tta: test-time augmentation: average the network output over symmetries of the input (flips,
        transposes; ``tta.SYMMETRY_SETS``): ``tta_symmetries`` of them on the finest ``tta_levels`` pyramid
        levels, ``tta_coarse_symmetries`` on the others (True).
    tta_levels: finest levels that get ``tta_symmetries`` (1: level 0, where the small craters are).
    tta_symmetries: 1, 2, 4 or 8 (4 = the row/column flips, 8 = with transposes) (8). NAC validation tiles,
        CNN alone, on level 0: F1 0.800 with 8, 0.795 with 4, 0.774 without.
    tta_coarse_symmetries: the same for the coarser levels (4: cheap there, and it keeps the sim scores and
        the sizes of large craters of the 4-flip default; 8 there moved a 40 px bowl's size from 53 to 55 px).
    bfloat16: run the convolutions in bfloat16 (autocast) when the CPU computes it natively
        (AVX512-BF16 / AMX; float32 otherwise) (True; ~2x faster, scores change by < 0.01).
    tile_px, margin_px: tiled inference on each level: core tile height (and width, see ``tile_width_px``)
        and context margin (>= half the 139 px receptive field), level pixels (1024, 96).
    tile_width_px: core tile width, level pixels (2048): levels up to this wide are cut into full-width strips
        ``tile_px`` high. On the 2-core Xeon (AVX-512, float32) the two 2000 x 1120 strips of a 2000^2 level cost
        17 % less than its four ~1100^2 squares (less margin overlap; the wider maps cost little in cache).
    """

    levels: int = 4
    min_diameter_px: float = 6.0
    coarse_d_min_px: float = 24.0
    level_d_max_px: float = 48.0
    min_score: float = 0.03
    min_confidence: float = 0.5
    nms_iou: float = 0.4
    flip_tta: bool = True
    tta_levels: int = 1
    tta_symmetries: int = 8
    tta_coarse_symmetries: int = 4
    bfloat16: bool = True
    tile_px: int = 1024
    margin_px: int = 96
    tile_width_px: int = 2048

    def __post_init__(self) -> None:
        for name in ("tta_symmetries", "tta_coarse_symmetries"):
            if getattr(self, name) not in SYMMETRY_SETS:
                raise ValueError(f"{name}: must be one of {sorted(SYMMETRY_SETS)}, got {getattr(self, name)}")

    def level_symmetries(self, level: int) -> tuple[Symmetry, ...]:
        """Symmetries whose outputs are averaged on pyramid ``level`` (0 = finest)."""
        if not self.flip_tta:
            return SYMMETRY_SETS[1]
        return SYMMETRY_SETS[self.tta_symmetries if level < self.tta_levels else self.tta_coarse_symmetries]


@functools.cache
def native_bfloat16() -> bool:
    """True when this CPU runs bfloat16 convolutions natively (AVX512-BF16 or AMX), so autocast pays.

    Uses torch's (private) CPU-feature probes; False when this torch build lacks them."""
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


@dataclass(frozen=True)
class Tile:
    """One inference tile of a pyramid level, level pixels: core origin ``y0, x0`` (the core is ``tile_px`` high
    and ``tile_width_px`` wide, clipped by the level), crop ``[ya, yb) x [xa, xb)`` = core plus context margin."""

    y0: int
    x0: int
    ya: int
    xa: int
    yb: int
    xb: int


_THREAD_STATE = threading.local()


def _pin_torch_threads(threads: int | None, force: bool = False) -> None:
    """Give the calling thread ``threads`` torch (OpenMP) threads (None: leave torch's default), once per thread
    unless ``force``.

    OpenMP's team size is per calling thread: a worker thread that never set it runs every convolution on a
    team of all cores (oneDNN), so two workers on two cores ran four busy threads."""
    if threads is not None and (force or getattr(_THREAD_STATE, "threads", None) != threads):
        torch.set_num_threads(threads)
        _THREAD_STATE.threads = threads


def _run_now(fn: Callable, *args: object) -> Future:
    """``fn(*args)`` run at once, as a completed Future (the executor-less path of :meth:`CnnDetector.detect`)."""
    future: Future = Future()
    future.set_result(fn(*args))
    return future


def _pad_to(image: np.ndarray, multiple: int) -> np.ndarray:
    h, w = image.shape
    return np.pad(image, ((0, -h % multiple), (0, -w % multiple)), mode="reflect" if min(h, w) > 1 else "edge")


def load_bundle(weights: str | Path) -> tuple[dict, dict]:
    """State dict and ``config.json`` of a weights file; FileNotFoundError says how to make them."""
    bundle = _read_config(Path(weights))
    return _load_state(Path(weights)), bundle


def _read_config(weights: Path) -> dict:
    """The ``config.json`` beside a weights file; FileNotFoundError (naming the weights first) says how to make
    them."""
    config_path = weights.with_name("config.json")
    for path in (weights, config_path):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: crater CNN weights not found; run `make train` to create them")
    return json.loads(config_path.read_text(encoding="utf-8"))


def _load_state(weights: Path) -> dict:
    """State dict of one network file; FileNotFoundError says how to make it."""
    if not weights.is_file():
        raise FileNotFoundError(f"{weights}: crater CNN weights not found; run `make train` to create them")
    return torch.load(weights, map_location="cpu", weights_only=True)


@dataclass(frozen=True)
class StyleSettings:
    """What ``config.json`` stores for one label style: its weights file beside ``config.json`` (None: the
    default style's, the file the bundle was loaded from), calibration parameters and confidence cut (None: the
    inference settings' own)."""

    weights: str | None
    calibration: dict
    min_confidence: float | None


def style_settings(bundle: dict, label_style: str, source: str | Path = "config.json") -> StyleSettings:
    """The :class:`StyleSettings` of ``label_style`` in a ``config.json`` ``bundle``; ValueError naming ``source``
    when the weights lack that style."""
    if label_style == LABEL_STYLES[0]:
        return StyleSettings(None, bundle.get("calibration", {}), None)
    style = bundle.get("label_styles", {}).get(label_style)
    if style is None:
        styles = [LABEL_STYLES[0], *bundle.get("label_styles", {})]
        raise ValueError(f"{source}: no label style {label_style!r} in these weights (they have {styles}); "
                         "run `make train` to create weights with it")
    return StyleSettings(style["weights"], style["calibration"], style["min_confidence"])


def style_weights_name(label_style: str) -> str:
    """File name of a non-default label style's network beside the default one (``crater_cnn_<style>.pt``)."""
    return f"crater_cnn_{label_style}.pt"


class CnnDetector:
    """The trained crater network wrapped for whole images of any size (see :meth:`detect`).

    ``label_style``: which craters it reports (``catalog.detect.label_styles``): "nac" (default) those the human NAC
    labellers count, "visible" also the faint ones the synthetic sites' visible-truth rule counts; each style has
    its own network (same architecture; ``weights`` is the default style's, the others' files lie beside it and
    are named in ``config.json``), calibration and confidence cut."""

    def __init__(self, weights: str | Path, device: str = "cpu", threads: int | None = None,
                 config: InferenceConfig | None = None, label_style: str = LABEL_STYLES[0]) -> None:
        weights = Path(weights)
        bundle = _read_config(weights)
        if threads is not None and threads < 1:
            raise ValueError(f"threads: must be >= 1, got {threads}")
        style = style_settings(bundle, label_style, weights.with_name("config.json"))
        state = _load_state(weights if style.weights is None else weights.with_name(style.weights))
        cut = style.min_confidence
        self.threads = threads
        _pin_torch_threads(threads, force=True)
        self.device = torch.device(device)
        self.label_style = label_style
        self.model_config = ModelConfig.from_dict(bundle["model"])
        known = {f.name for f in fields(InferenceConfig)}
        stored = {k: v for k, v in bundle.get("inference", {}).items() if k in known}
        self.config = config or InferenceConfig(**{**stored, **({} if cut is None else {"min_confidence": cut})})
        self.calibration = Calibration(**style.calibration)
        net = CraterNet(self.model_config)
        net.load_state_dict(state)
        self.net = InferenceNet(net.eval()).to(self.device)

    def _run_net(self, batch: torch.Tensor) -> torch.Tensor:
        """Network output (float32, on the CPU) for a (N, 1, H, W) batch, in bfloat16 when configured."""
        use_bf16 = self.config.bfloat16 and self.device.type == "cpu" and native_bfloat16()
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
            return self.net(batch.to(self.device)).float().cpu()

    @torch.inference_mode()
    def _pass(self, crop: torch.Tensor, sym: Symmetry) -> torch.Tensor:
        """Network output (4, G, G') of one padded crop (1, 1, H, W) under ``sym``, in the crop's frame.

        One network call per symmetry: on this CPU a batch of four crops costs more per pixel than four
        single crops (its activations overflow the cache)."""
        _pin_torch_threads(self.threads)
        return sym.undo(self._run_net(sym.apply(crop))[0])

    def _tiles(self, shape: tuple[int, int]) -> list[Tile]:
        """Tiles covering a level of ``shape`` (level pixels): ``tile_px`` x ``tile_width_px`` cores with
        ``margin_px`` context."""
        cfg = self.config
        h, w = shape
        return [Tile(y0, x0, max(0, y0 - cfg.margin_px), max(0, x0 - cfg.margin_px),
                     min(h, y0 + cfg.tile_px + cfg.margin_px), min(w, x0 + cfg.tile_width_px + cfg.margin_px))
                for y0 in range(0, h, cfg.tile_px) for x0 in range(0, w, cfg.tile_width_px)]

    @torch.inference_mode()
    def _tile_peaks(self, tile: Tile, outputs: list[Future]) -> np.ndarray:
        """Raw circles (k, 4) of one tile, in level pixels, from its per-symmetry outputs averaged in order."""
        cfg = self.config
        total = outputs[0].result()
        for out in outputs[1:]:
            total.add_(out.result())
        peaks = decode_peaks(total / len(outputs), self.model_config.stride, cfg.min_score)
        peaks[:, 0] += tile.xa
        peaks[:, 1] += tile.ya
        core = ((peaks[:, 0] >= tile.x0 - 0.5) & (peaks[:, 0] < tile.x0 + cfg.tile_width_px - 0.5)
                & (peaks[:, 1] >= tile.y0 - 0.5) & (peaks[:, 1] < tile.y0 + cfg.tile_px - 0.5))
        return peaks[core]

    def _raw_circles(self, levels: Iterable[np.ndarray], executor: Executor | None) -> list[np.ndarray]:
        """Raw circles (k, 4) per normalised pyramid level (level pixels).

        Every network pass (one tile under one symmetry) is a task of ``executor`` (run here when None); one
        tile is queued ahead of the one being averaged, so the workers never wait for the caller, and memory
        stays bounded by two tiles' outputs."""
        submit = executor.submit if executor is not None else _run_now
        found: list[list[np.ndarray]] = []
        pending: deque = deque()
        for k, level in enumerate(levels):
            found.append([])
            symmetries = self.config.level_symmetries(k)
            for tile in self._tiles(level.shape):
                crop = torch.from_numpy(_pad_to(level[tile.ya:tile.yb, tile.xa:tile.xb], _ALIGN))[None, None]
                pending.append((k, tile, [submit(self._pass, crop, sym) for sym in symmetries]))
                if len(pending) > 1:
                    k_done, *done = pending.popleft()
                    found[k_done].append(self._tile_peaks(*done))
        for k_done, *done in pending:
            found[k_done].append(self._tile_peaks(*done))
        return [np.concatenate(f) if f else np.zeros((0, 4)) for f in found]

    def _pyramid(self, image: np.ndarray) -> Iterator[np.ndarray]:
        """Normalised pyramid levels (2x box downsamples of ``image``), at most ``config.levels``, built one at a
        time (the workers start on a level while the next one is built)."""
        level = image
        for k in range(self.config.levels):
            if k:
                h, w = level.shape
                level = downsample(level[: h // 2 * 2, : w // 2 * 2], 2)
                if min(level.shape) < _ALIGN:
                    return
            yield normalize(level)

    def detect(self, image: np.ndarray, resolution_m: float, executor: Executor | None = None) -> pd.DataFrame:
        """Craters in a single-band ``image`` (uint8/uint16/float, any size; NaN = no data).

        ``resolution_m`` (m/px) is checked but does not rescale anything: the network works in pixels
        and was trained over 0.25-2 m/px. Returns a DataFrame with ``image_col_px, image_row_px``
        (centre, pixel-index frame of ``image``: pixel i spans [i - 0.5, i + 0.5]), ``image_diameter_px``
        and ``confidence`` (calibrated probability of a true crater), sorted by confidence.

        ``executor``: where the network passes (one per tile and test-time symmetry) run, e.g. a thread pool
        shared with other detectors (torch releases the GIL; give each worker one torch thread); None = here,
        one after the other. The result does not depend on it.
        """
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m: must be a positive number of metres per pixel, got {resolution_m}")
        raw = np.asarray(image)
        if raw.ndim != 2 or raw.size == 0 or not (np.issubdtype(raw.dtype, np.number) or raw.dtype == bool):
            raise ValueError(f"image: expected a non-empty 2-D numeric array, got shape {raw.shape} {raw.dtype}")
        raw = raw.astype(np.float32)
        valid = np.isfinite(raw)
        if not valid.any():
            return pd.DataFrame({c: np.zeros(0) for c in COLUMNS})
        if not valid.all():
            raw = np.where(valid, raw, np.float32(np.median(raw[valid])))
        cfg = self.config
        circles = []
        for k, peaks in enumerate(self._raw_circles(self._pyramid(raw), executor)):
            factor = 2 ** k
            d_min = cfg.min_diameter_px / factor if k == 0 else cfg.coarse_d_min_px
            peaks = peaks[(peaks[:, 2] >= d_min) & (peaks[:, 2] <= cfg.level_d_max_px)]
            peaks[:, :2] = level_to_input_px(peaks[:, :2], factor)
            peaks[:, 2] *= factor
            circles.append(peaks)
            log.debug("level %d (x%d): %d candidates", k, factor, len(peaks))
        circles = np.concatenate(circles).reshape(-1, 4)
        h, w = raw.shape  # drop peaks that the alignment padding put outside the image
        circles = circles[(circles[:, 0] >= -0.5) & (circles[:, 0] < w - 0.5)
                          & (circles[:, 1] >= -0.5) & (circles[:, 1] < h - 0.5)]
        circles[:, 3] = self.calibration.apply(circles[:, 3], circles[:, 2])
        circles = circles[circles[:, 3] >= cfg.min_confidence]
        circles = circles[circle_nms(circles, cfg.nms_iou)]
        return pd.DataFrame(circles, columns=list(COLUMNS))


def bundle_config(model: ModelConfig, inference: InferenceConfig, calibration: Calibration, extra: dict,
                  styles: dict[str, tuple[Calibration, float]] | None = None) -> dict:
    """The ``config.json`` content that :func:`load_bundle` reads: ``calibration`` and ``inference`` of the default
    label style, ``styles`` the (calibration, confidence cut) of the others, whose networks are the files
    :func:`style_weights_name` beside the default one; ``extra`` adds provenance keys."""
    out = {"model": model.to_dict(), "inference": asdict(inference), "calibration": calibration.to_dict()}
    if styles:
        out["label_styles"] = {name: {"weights": style_weights_name(name), "calibration": cal.to_dict(),
                                      "min_confidence": cut} for name, (cal, cut) in styles.items()}
    return {**out, **extra}
