"""``python -m catalog.detect.train --out models/crater_cnn``: train, calibrate and save the crater CNN.

Trains :class:`~catalog.detect.cnn.model.CraterNet` on patches of synthetic renderings (``sim``) and of
the real NAC training tiles (minus the fixed validation tiles), mixed, then fine-tuned on the real tiles
only (synthetic-to-real adaptation), refits the size output at the native scale (``cnn.native_size``), trains
the "visible" label style's network from it on synthetic patches (:func:`train_visible_style`), then fits the
confidence calibrations on the validation tiles (the visible style's on held-out synthetic images) and
writes ``crater_cnn.pt`` and ``crater_cnn_visible.pt`` (state dicts) and ``config.json`` (architecture, inference
settings, calibrations, training provenance and validation scores) into ``--out``; the saved weights are the
moving average of the last ~1000 steps' weights (``TrainConfig.ema_decay``). A fixed step count, seed and thread count
make the run reproducible on one kind of CPU; ``--minutes`` caps wall time for experiments (then it is not).
"""
from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from catalog.detect.cnn import validate
from catalog.detect.cnn.calibration import Calibration, fit_calibration
from catalog.detect.cnn.distill import TtaTeacher, distill_loss
from catalog.detect.cnn.detector import (CnnDetector, InferenceConfig, bundle_config, load_bundle, native_bfloat16,
                                         style_weights_name)
from catalog.detect.cnn.loss import crater_loss
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.nac import DEFAULT_NAC_DIR, VALIDATION_TILES, load_nac_sources, nac_tile_names
from catalog.detect.cnn.native_size import NativeSizeConfig, fit_native_size
from catalog.detect.cnn.sampler import PatchSampler, SamplerConfig
from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.synthetic import DEFAULT_CACHE, LABEL_RULES, SynthConfig, load_synthetic

log = logging.getLogger("catalog.detect.train")

WEIGHTS_NAME = "crater_cnn.pt"
#: training steps of a ``--quick`` smoke run (at 200 the network found too few validation craters to calibrate)
QUICK_STEPS = 600


@dataclass(frozen=True)
class VisibleStyleConfig:
    """The network of label style "visible" (``catalog.detect.label_styles``): a copy of the trained NAC-style
    network trained further, every parameter, on synthetic patches only, whose positives follow the visible-truth
    rule that the style reports. The NAC-style network's last stage is a fine-tune on the real tiles, which makes
    it skip the faint craters the NAC labellers skip; this stage undoes that for the other convention.

    steps: AdamW steps (3000; 0 = no visible style). lr: peak learning rate of their one-cycle schedule (1e-3).
    ema_decay: the saved weights' moving average decay per step (0 = the last step's weights).
    extra_sim_seeds: [first, stop) of the synthetic images this stage trains on besides the main training's
    (seeds 0 .. ``--sim-images`` - 1): (5000, 5448), 448 more renderings of the same generator whose seeds no other
    stage or evaluation uses.
    calibration_seeds: [first, stop) of the synthetic images the style's calibration and confidence cut are
    fitted on ((64, 80): after the training images 0-63, before the CNN's own held-out images 1000-1011; the
    evaluation's sim sites are drawn by another generator).
    Round 14 (``docs/benchmarks/detect_cnn.md``): sim tuning sites F1 0.812 with round 13's second heatmap head on
    the frozen NAC body, 0.865 with this network after 1000 steps on the 64 main images. Round 16: 0.881 after 3000
    steps on 512 images, against 0.863 for 1000 steps on 64 and 0.873 for 2000 on 256 (all three trained in float32).
    """

    steps: int = 3000
    lr: float = 1e-3
    ema_decay: float = 0.0
    extra_sim_seeds: tuple[int, int] = (5000, 5448)
    calibration_seeds: tuple[int, int] = (64, 80)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation schedule.

    steps: optimiser steps in total (8000; 4000 gave NAC validation F1 0.787, 6000 0.796; round 9: 8000 with the
        moving average below, sim tuning F1 +1.5-3 points over 6000);
        finetune_fraction: final share of them on real tiles only (0.25). batch: patches per step (16).
        lr: peak AdamW learning rate of the one-cycle schedule (3e-3). weight_decay: AdamW decay (1e-4).
        seed: seeds torch and the sampler (0).
    bfloat16: forward pass under bfloat16 autocast where the CPU computes it natively (AVX512-BF16 /
        AMX), loss and weights in float32 (True: ~1.7x faster steps; float32 where the CPU lacks it, which
        changes the weights slightly).
    distill_steps: steps of the self-distillation stage after the ``steps`` above (0 = none): the network
        trained so far becomes a frozen teacher whose ``distill_symmetries``-averaged output the student
        (warm-started from it) learns in one pass (``cnn.distill``), beside the label loss. Not adopted: from
        the committed weights (NAC validation F1 0.801 with 8/4 symmetries, 0.773 in one pass), float32
        students scored 0.764 in one pass (1500 steps, lr 1e-3, weight 1, half real patches), 0.772 (800
        steps, lr 3e-4, real only) and 0.773 (600 steps, the defaults below): no better than one pass.
    distill_lr: peak learning rate of that stage's one-cycle schedule (3e-4).
    distill_weight: weight of the distillation loss against the label loss (4.0).
    distill_symmetries: symmetries the teacher averages (8, the level-0 test-time augmentation it replaces).
    distill_nac_fraction: share of real patches in the distillation stage (1.0, as the fine-tune it follows).
    ema_decay: the saved weights are the exponential moving average of the training steps' weights and batch-norm
        statistics with this decay per step (``torch.optim.swa_utils.AveragedModel``; 0 = the last step's
        weights). 0.999 reaches ~1000 of the 2000 fine-tune steps back, so the saved network leans from the
        fine-tuned towards the mixed-training weights of the same basin: sim tuning F1 +1.5-2 points at NAC
        F1 -0.1 to +0.2 (round 9, docs/benchmarks/detect_cnn.md; 0.9995 gained more on sim but cost NAC up to
        3 points with 6000 steps). Not applied to the distillation stage.
    native_size: the last stage, after training (and distillation): the log-diameter output refitted at the
        sources' native scale (``cnn.native_size``; steps 0 = skip). Round 12: NAC validation median detected /
        labelled diameter at 8-12 px 0.89-0.91 -> 0.93-0.98; fused NAC F1 0.796 -> 0.795 under the evaluation's
        rule, 0.673 -> 0.730 with detections under 8 px dropped before matching, 0.733 -> 0.743 with every
        detection scored; held-out sim F1 0.810 -> 0.802.
    visible_style: after that, the network of label style "visible" (:class:`VisibleStyleConfig`), trained from
        the NAC-style one; the NAC-style network does not change.
    """

    steps: int = 8000
    finetune_fraction: float = 0.25
    batch: int = 16
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    bfloat16: bool = True
    distill_steps: int = 0
    distill_lr: float = 3e-4
    distill_weight: float = 4.0
    distill_symmetries: int = 8
    distill_nac_fraction: float = 1.0
    ema_decay: float = 0.999
    native_size: NativeSizeConfig = NativeSizeConfig()
    visible_style: VisibleStyleConfig = VisibleStyleConfig()


def _optimise(net: CraterNet, sampler: PatchSampler, config: TrainConfig, steps: int, lr: float,
              nac_fraction: Callable[[int], float | None], teacher: TtaTeacher | None,
              minutes: float | None, ema_decay: float = 0.0) -> dict:
    """``steps`` AdamW steps (one-cycle to ``lr``) of ``net`` on sampler batches (real share per step from
    ``nac_fraction``), with the distillation loss when a ``teacher`` is given; with ``ema_decay`` > 0, ``net``
    ends with the moving average of its weights over the steps. Returns the training log."""
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=config.weight_decay)
    ema = (AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(ema_decay), use_buffers=True)
           if ema_decay > 0 else None)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    use_bf16 = config.bfloat16 and native_bfloat16()
    start, history, running = time.monotonic(), [], []
    net.train()
    for step in range(steps):
        batch = sampler.batch(config.batch, nac_fraction=nac_fraction(step))
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
            output = net(batch["image"])
        loss, parts = crater_loss(output.float(), batch)
        if teacher is not None:
            soft, soft_parts = distill_loss(output.float(), teacher(batch["image"]), (batch["heat"] >= 1.0).sum())
            loss, parts = loss + config.distill_weight * soft, {**parts, **soft_parts}
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if ema is not None:
            ema.update_parameters(net)
        running.append(parts)
        if (step + 1) % 100 == 0 or step + 1 == steps:
            mean = {k: float(np.mean([r[k] for r in running])) for k in running[0]}
            elapsed = time.monotonic() - start
            history.append({"step": step + 1, "elapsed_s": round(elapsed, 1), **mean})
            log.info("step %d/%d  %s  %.0f s", step + 1, steps, "  ".join(f"{k} {v:.3f}" for k, v in mean.items()),
                     elapsed)
            running = []
            if minutes is not None and elapsed > 60.0 * minutes:
                log.warning("stopping at step %d: --minutes %.1f reached", step + 1, minutes)
                break
    if ema is not None:
        net.load_state_dict(ema.module.state_dict())
    net.eval()
    return {"steps_run": step + 1, "train_seconds": round(time.monotonic() - start, 1), "history": history}


def train_network(sampler: PatchSampler, model_config: ModelConfig, config: TrainConfig,
                  minutes: float | None = None) -> tuple[CraterNet, dict]:
    """Optimise a fresh network on ``sampler`` batches; returns it (eval mode) and a training log."""
    torch.manual_seed(config.seed)
    net = CraterNet(model_config)
    finetune_from = int(config.steps * (1.0 - config.finetune_fraction))
    train_log = _optimise(net, sampler, config, config.steps, config.lr,
                          lambda step: 1.0 if step >= finetune_from else None, None, minutes, config.ema_decay)
    return net, train_log


def distill_network(teacher_net: CraterNet, sampler: PatchSampler, config: TrainConfig,
                    minutes: float | None = None) -> tuple[CraterNet, dict]:
    """Self-distillation stage (see :class:`TrainConfig`): a copy of ``teacher_net`` trained for
    ``config.distill_steps`` to reproduce the teacher's symmetry-averaged output; returns it (eval mode) and a log."""
    torch.manual_seed(config.seed + 1)
    teacher = TtaTeacher(teacher_net, config.distill_symmetries)
    student = copy.deepcopy(teacher_net)
    train_log = _optimise(student, sampler, config, config.distill_steps, config.distill_lr,
                          lambda step: config.distill_nac_fraction, teacher, minutes)
    return student, train_log


def train_visible_style(net: CraterNet, sim_sources: list[Source], config: TrainConfig,
                        sampler_config: SamplerConfig = SamplerConfig(), minutes: float | None = None
                        ) -> tuple[CraterNet, dict]:
    """The label style "visible" network (:class:`VisibleStyleConfig`): a copy of ``net`` trained by the crater
    loss on patches of ``sim_sources`` (synthetic images labelled by the visible-truth rule) drawn with
    ``sampler_config``, seeded by ``config.seed + 3``; ``net`` is not modified. Returns it (eval mode) and a log."""
    if not sim_sources:
        raise ValueError("sim_sources: the visible style's network needs synthetic training images")
    style = config.visible_style
    torch.manual_seed(config.seed + 3)
    sampler = PatchSampler(sim_sources, net.config, sampler_config, seed=config.seed + 3)
    student = copy.deepcopy(net)
    train_log = _optimise(student, sampler, config, style.steps, style.lr, lambda step: None, None, minutes,
                          style.ema_decay)
    return student, train_log


def calibrate(weights: Path, val_sources: list[Source], inference: InferenceConfig,
              write_config: Callable[[InferenceConfig, Calibration], None],
              label_style: str = "nac") -> tuple[Calibration, float, dict]:
    """Fit ``label_style``'s calibration on the validation sources, pick the F1-best confidence cut and score it.

    ``write_config`` stores a (inference, calibration) pair of that style next to ``weights`` (the inference's
    ``min_confidence`` is the style's cut) so the detector can be reloaded with it; the detections are re-matched
    after calibration because the size term of the calibration may reorder them.
    """
    open_inference = replace(inference, min_confidence=0.0)
    write_config(open_inference, Calibration())
    raw = validate.evaluate(CnnDetector(weights, label_style=label_style), val_sources)
    calibration = fit_calibration(raw.det[:, 3], raw.det[:, 2], raw.det_truth >= 0)
    write_config(open_inference, calibration)
    calibrated = validate.evaluate(CnnDetector(weights, label_style=label_style), val_sources)
    cuts = np.round(np.arange(0.2, 0.71, 0.05), 2)
    f1 = [validate.scores(calibrated, min_confidence=c)["f1"] for c in cuts]
    best = float(cuts[int(np.nanargmax(f1))])
    write_config(replace(inference, min_confidence=best), calibration)
    return calibration, best, validate.scores(calibrated, min_confidence=best)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m catalog.detect.train", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder, e.g. models/crater_cnn")
    parser.add_argument("--nac-dir", type=Path, default=DEFAULT_NAC_DIR,
                        help="real NAC tiles with labels (default ../shared/data/lro_nac_ce4/train)")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE,
                        help="cache of synthetic training images (default build/cnn_data)")
    parser.add_argument("--sim-images", type=int, default=64,
                        help="synthetic training images, sim seeds 0..N-1 (64; 0 = real tiles only)")
    parser.add_argument("--sim-labels", choices=LABEL_RULES, default=SynthConfig.label_rule,
                        help="which synthetic craters are positives "
                             f"(SynthConfig.label_rule; default {SynthConfig.label_rule})")
    parser.add_argument("--seed", type=int, default=TrainConfig.seed)
    parser.add_argument("--steps", type=int, default=TrainConfig.steps)
    parser.add_argument("--bfloat16", action=argparse.BooleanOptionalAction, default=TrainConfig.bfloat16,
                        help="bfloat16 autocast forward pass where the CPU has it natively (default: on, how the "
                             "committed weights were trained; --no-bfloat16 for float32)")
    parser.add_argument("--ema-decay", type=float, default=TrainConfig.ema_decay,
                        help="decay per step of the saved weights' moving average (TrainConfig.ema_decay; 0 = the "
                             "last step's weights)")
    parser.add_argument("--distill-steps", type=int, default=TrainConfig.distill_steps,
                        help="steps of the self-distillation stage after the training steps (see TrainConfig)")
    parser.add_argument("--native-size-steps", type=int, default=NativeSizeConfig.steps,
                        help="steps of the last stage, the native-scale size fit (cnn.native_size; 0 = skip)")
    parser.add_argument("--visible-steps", type=int, default=VisibleStyleConfig.steps,
                        help="steps of the visible label style's network (VisibleStyleConfig; 0 = no such style)")
    parser.add_argument("--init", type=Path, default=None,
                        help="experiments: skip the training steps and run the later stages (distillation, native-"
                             "scale size fit, visible style's network) from these weights (a crater_cnn.pt)")
    parser.add_argument("--tta-symmetries", type=int, default=InferenceConfig.tta_symmetries,
                        help="test-time symmetries on level 0 stored in config.json and calibrated for")
    parser.add_argument("--tta-coarse-symmetries", type=int, default=InferenceConfig.tta_coarse_symmetries,
                        help="the same on the coarser levels")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: 600 steps (the fewest whose network can be calibrated), 4 synthetic images")
    parser.add_argument("--minutes", type=float, default=None, help="wall-time cap (breaks reproducibility)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (1; `make train` passes 2, as the committed weights were trained; "
                             "another count changes the floating-point reduction order and hence the weights slightly)")
    return parser


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> InferenceConfig:
    """Reject inconsistent arguments (``parser.error``); returns the inference settings they give."""
    for name in ("steps", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: must be >= 1, got {getattr(args, name)}")
    if not 0.0 <= args.ema_decay < 1.0:
        parser.error(f"--ema-decay: must be in [0, 1), got {args.ema_decay}")
    for name in ("sim_images", "distill_steps", "native_size_steps", "visible_steps"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(args, name)}")
    if args.init is not None and args.distill_steps == 0 and args.native_size_steps == 0 \
            and args.visible_steps == 0:
        parser.error("--init: needs --distill-steps, --native-size-steps or --visible-steps > 0")
    if args.visible_steps and args.sim_images == 0:
        parser.error("--visible-steps: needs synthetic images (--sim-images > 0)")
    try:
        return InferenceConfig(tta_symmetries=args.tta_symmetries, tta_coarse_symmetries=args.tta_coarse_symmetries)
    except ValueError as exc:
        parser.error(str(exc))


def _train_config(args: argparse.Namespace) -> TrainConfig:
    """The stages' settings from the arguments (``--quick`` shortens every stage)."""
    visible_style = replace(VisibleStyleConfig(), steps=args.visible_steps)
    if args.quick:
        visible_style = replace(visible_style, steps=min(visible_style.steps, 50), calibration_seeds=(64, 66),
                                extra_sim_seeds=(5000, 5002))
    return TrainConfig(steps=QUICK_STEPS if args.quick else args.steps, seed=args.seed, bfloat16=args.bfloat16,
                       ema_decay=args.ema_decay,
                       distill_steps=min(args.distill_steps, 100) if args.quick else args.distill_steps,
                       native_size=replace(NativeSizeConfig(), steps=min(args.native_size_steps, 50) if args.quick
                                           else args.native_size_steps), visible_style=visible_style)


@dataclass
class TrainedNetworks:
    """What the training stages produced: the NAC style's network, the visible style's (or None), the model
    configuration and the stages' logs."""

    net: CraterNet
    visible_net: CraterNet | None
    model_config: ModelConfig
    log: dict


def _run_stages(args: argparse.Namespace, config: TrainConfig, train_sources: list[Source],
                sim_sources: list[Source], sampler_config: SamplerConfig, synth: SynthConfig) -> TrainedNetworks:
    """Training (or ``--init`` weights), then self-distillation, the native-scale size fit and the visible style's
    network, each where ``config`` gives it steps."""
    model_config = ModelConfig()
    sampler = PatchSampler(train_sources + sim_sources, model_config, sampler_config, seed=config.seed)
    if args.init is None:
        net, train_log = train_network(sampler, model_config, config, args.minutes)
    else:
        state, bundle = load_bundle(args.init)
        model_config = ModelConfig.from_dict(bundle["model"])
        net, train_log = CraterNet(model_config), {"init": str(args.init)}
        net.load_state_dict(state)
    if config.distill_steps:  # a fresh sampler: the stage gives the same weights after --init
        distill_sampler = PatchSampler(train_sources + sim_sources, model_config, sampler_config, seed=config.seed + 1)
        net, distill_log = distill_network(net, distill_sampler, config, args.minutes)
        train_log = {**train_log, "distillation": distill_log}
    if config.native_size.steps:
        fit_log = fit_native_size(net, train_sources + sim_sources, config.native_size, sampler_config,
                                  seed=config.seed + 2)
        train_log = {**train_log, "native_size_log": fit_log}
        log.info("native-scale size fit: %d steps", config.native_size.steps)
    visible_net = None
    if config.visible_style.steps:
        style = config.visible_style
        extra = load_synthetic(range(*style.extra_sim_seeds), args.cache, synth, workers=args.threads)
        log.info("visible label style's network: %d steps on %d synthetic images", style.steps,
                 len(sim_sources) + len(extra))
        visible_net, style_log = train_visible_style(net, sim_sources + extra, config, sampler_config, args.minutes)
        train_log = {**train_log, "visible_style_log": style_log}
    return TrainedNetworks(net, visible_net, model_config, train_log)


def save_calibrated_bundle(out: Path, trained: TrainedNetworks, inference: InferenceConfig, provenance: dict,
                           val_sources: list[Source], config: TrainConfig, cache: Path, synth: SynthConfig) -> None:
    """Write the networks and ``config.json`` to ``out``, calibrated on the NAC validation tiles and, for the visible
    style, on held-out synthetic images; the validation scores go into its provenance.

    The bundle is assembled in a staging folder inside ``out`` and moved into place only once every calibration
    has succeeded, so a failed run leaves the bundle already in ``out`` intact. Raises ValueError when a network
    finds too few craters to calibrate (an undertrained network)."""
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".train-", dir=out))
    try:
        _write_bundle(staging, trained, inference, provenance, val_sources, config, cache, synth)
        for path in sorted(staging.iterdir()):
            os.replace(path, out / path.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_bundle(folder: Path, trained: TrainedNetworks, inference: InferenceConfig, provenance: dict,
                  val_sources: list[Source], config: TrainConfig, cache: Path, synth: SynthConfig) -> None:
    """The networks and the calibrated ``config.json`` in ``folder`` (see :func:`save_calibrated_bundle`)."""
    weights, config_path = folder / WEIGHTS_NAME, folder / "config.json"
    for network, path in ((trained.net, weights), (trained.visible_net, folder / style_weights_name("visible"))):
        if network is not None:
            torch.save(network.state_dict(), path)

    def write_config(inference_: InferenceConfig, calibration_: Calibration,
                     styles: dict[str, tuple[Calibration, float]] | None = None) -> None:
        config_path.write_text(json.dumps(bundle_config(trained.model_config, inference_, calibration_, provenance,
                                                        styles), indent=1))

    calibration, cut, val_scores = calibrate(weights, val_sources, inference, write_config)
    provenance["validation"] = {"nac": val_scores}
    final = replace(inference, min_confidence=cut)
    write_config(final, calibration)
    log.info("validation (NAC, D >= 8 px, confidence >= %.2f): P %.3f R %.3f F1 %.3f", cut,
             val_scores["precision"], val_scores["recall"], val_scores["f1"])
    if trained.visible_net is None:
        return
    seeds = range(*config.visible_style.calibration_seeds)
    held_out = load_synthetic(seeds, cache, synth)
    visible = calibrate(weights, held_out, inference, lambda inf, cal: write_config(
        final, calibration, {"visible": (cal, inf.min_confidence)}), label_style="visible")
    provenance["validation"]["visible"] = {"sim_seeds": [seeds.start, seeds.stop], **visible[2]}
    write_config(final, calibration, {"visible": visible[:2]})
    log.info("validation (visible style, synthetic images %d-%d, confidence >= %.2f): P %.3f R %.3f F1 %.3f",
             seeds.start, seeds.stop - 1, visible[1], visible[2]["precision"], visible[2]["recall"],
             visible[2]["f1"])


def main(argv: list[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    inference = _check_args(parser, args)
    torch.set_num_threads(args.threads)
    try:
        names = nac_tile_names(args.nac_dir)
        missing = sorted(set(VALIDATION_TILES) - set(names))
        if missing:
            raise ValueError(f"{args.nac_dir}: validation tiles missing: {missing}")
        train_sources = load_nac_sources(args.nac_dir, [n for n in names if n not in VALIDATION_TILES])
        val_sources = load_nac_sources(args.nac_dir, list(VALIDATION_TILES))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    config = _train_config(args)
    sampler_config, synth = SamplerConfig(), SynthConfig(label_rule=args.sim_labels)
    sim_seeds = range(min(args.sim_images, 4) if args.quick else args.sim_images)
    sim_sources = load_synthetic(sim_seeds, args.cache, synth, workers=args.threads)
    log.info("training on %d NAC tiles and %d synthetic images; validation tiles %s", len(train_sources),
             len(sim_sources), ", ".join(VALIDATION_TILES))
    trained = _run_stages(args, config, train_sources, sim_sources, sampler_config, synth)
    provenance = {"training": {**asdict(config), "sampler": asdict(sampler_config), "synthetic": asdict(synth),
                               "sim_seeds": [sim_seeds.start, sim_seeds.stop], **trained.log,
                               "nac_train_tiles": [s.name for s in train_sources],
                               "nac_validation_tiles": list(VALIDATION_TILES)}}
    try:
        save_calibrated_bundle(args.out, trained, inference, provenance, val_sources, config, args.cache, synth)
    except ValueError as exc:
        print(f"error: {args.out}: calibration failed, the bundle there is unchanged: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
