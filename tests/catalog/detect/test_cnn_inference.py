"""CPU inference graph equals the trained network; test-time symmetries are undone exactly."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from catalog.detect.cnn import COLUMNS, DEFAULT_WEIGHTS, CnnDetector, InferenceConfig
from catalog.detect.cnn.detector import native_bfloat16
from catalog.detect.cnn.inference_net import InferenceNet, Pointwise, add_upsampled_
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.postprocess import decode_peaks
from catalog.detect.cnn.tta import SYMMETRY_SETS, Symmetry


def _trained_like(config: ModelConfig) -> CraterNet:
    """A randomly initialised net whose batch norms hold non-trivial statistics (as after training)."""
    torch.manual_seed(1)
    net = CraterNet(config)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    return net.eval()


@pytest.mark.parametrize("stride", [2, 4])
def test_inference_graph_matches_the_network(stride: int) -> None:
    net = _trained_like(ModelConfig(stride=stride))
    x = torch.randn(2, 1, 64, 96)
    with torch.inference_mode():
        expected = net(x)
        got = InferenceNet(net)(x)
    assert got.shape == expected.shape
    assert torch.allclose(got, expected, atol=1e-4, rtol=1e-4)
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())  # the trained net is left as it was


def _pointwise_pair() -> tuple[Pointwise, Pointwise, torch.Tensor]:
    """A 24 -> 4 head with the trained head's bias scale, its compensated twin, and bfloat16 NHWC features."""
    torch.manual_seed(2)
    weight, bias = 0.3 * torch.randn(4, 24), torch.tensor([-3.78, 2.29, -0.02, -0.02])
    x = torch.randn(2, 24, 40, 56).bfloat16().contiguous(memory_format=torch.channels_last)
    return Pointwise(weight, bias), Pointwise(weight, bias, compensated=True), x


def test_compensated_head_leaves_float32_products_alone() -> None:
    plain, compensated, x = _pointwise_pair()
    with torch.inference_mode():
        assert torch.equal(compensated(x.float()), plain(x.float()))


@pytest.mark.skipif(not native_bfloat16(), reason="the bfloat16 inference path runs only on CPUs with native bfloat16")
def test_compensated_head_gives_float32_accuracy_from_bfloat16_features() -> None:
    """Under bfloat16 autocast the plain product rounds the head's outputs by ~1e-2; the compensated one returns
    float32 within 1e-4 of the float32 product of the same (bfloat16) features."""
    plain, compensated, x = _pointwise_pair()
    with torch.inference_mode():
        reference = plain(x.float())
        with torch.autocast("cpu", dtype=torch.bfloat16):
            rounded, exact = plain(x), compensated(x)
    assert exact.dtype == torch.float32
    assert (exact - reference).abs().max() < 1e-4
    assert (rounded.float() - reference).abs().max() > 1e-3


def test_add_upsampled_checks_the_sizes() -> None:
    fine = torch.zeros(1, 2, 4, 6).contiguous(memory_format=torch.channels_last)
    coarse = torch.arange(6.0).reshape(1, 1, 2, 3).expand(1, 2, 2, 3)
    out = add_upsampled_(fine, coarse)
    assert torch.equal(out, torch.nn.functional.interpolate(coarse, scale_factor=2, mode="nearest"))
    with pytest.raises(ValueError, match="twice"):
        add_upsampled_(torch.zeros(1, 2, 5, 6).contiguous(memory_format=torch.channels_last), coarse)


@pytest.mark.parametrize("sym", SYMMETRY_SETS[8])
def test_symmetry_undo_returns_a_peak_to_its_place(sym: Symmetry) -> None:
    """One crater at grid cell (row 3, column 5) with sub-cell offset (+0.3 col, -0.2 row) on a 7 x 9 grid; its
    output in the transformed frame is written by hand, ``undo`` must bring centre and size back."""
    rows, cols, r, c, dc, dr = 7, 9, 3, 5, 0.3, -0.2
    n_r, n_c = (cols, rows) if sym.transpose else (rows, cols)
    tr, tc, tdc, tdr = (c, r, dr, dc) if sym.transpose else (r, c, dc, dr)
    if -1 in sym.flip:
        tc, tdc = n_c - 1 - tc, -tdc
    if -2 in sym.flip:
        tr, tdr = n_r - 1 - tr, -tdr
    out = torch.zeros(4, n_r, n_c)
    out[0] = -9.0
    out[0, tr, tc], out[1, tr, tc], out[2, tr, tc], out[3, tr, tc] = 3.0, np.log(12.0), tdc, tdr
    back = sym.undo(out.clone())
    assert back.shape == (4, rows, cols)
    peaks = decode_peaks(back, 2, 0.5)
    assert len(peaks) == 1
    assert np.allclose(peaks[0, :3], [(c + dc + 0.5) * 2 - 0.5, (r + dr + 0.5) * 2 - 0.5, 12.0], atol=1e-5)


def test_symmetry_apply_and_undo_are_inverse_on_images() -> None:
    x = torch.arange(12.0).reshape(1, 1, 3, 4)
    for sym in SYMMETRY_SETS[8]:
        y = sym.apply(x)
        assert sorted(y.flatten().tolist()) == sorted(x.flatten().tolist())
        assert torch.equal(sym.undo(torch.cat([y[0]] * 2 + [torch.zeros_like(y[0])] * 2))[0], x[0, 0])
    assert len(set(tuple(s.apply(x).flatten().tolist()) for s in SYMMETRY_SETS[8])) == 8


def test_level_symmetries_follow_the_config() -> None:
    config = InferenceConfig(flip_tta=True, tta_levels=1, tta_symmetries=8, tta_coarse_symmetries=1)
    assert config.level_symmetries(0) == SYMMETRY_SETS[8]
    assert config.level_symmetries(1) == SYMMETRY_SETS[1]
    assert replace(config, tta_coarse_symmetries=4).level_symmetries(3) == SYMMETRY_SETS[4]
    assert replace(config, flip_tta=False).level_symmetries(0) == SYMMETRY_SETS[1]
    with pytest.raises(ValueError, match="^tta_symmetries"):
        InferenceConfig(tta_symmetries=3)
    with pytest.raises(ValueError, match="^tta_coarse_symmetries"):
        InferenceConfig(tta_coarse_symmetries=0)


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed weights (run `make train`)")
def test_tile_layout_and_thread_pool_do_not_change_the_detections() -> None:
    """Strips or squares, passes here or on a 2-thread pool: the same circles (the margin covers the receptive
    field and the tiles stay on the 16 px grid), and the image needs several tiles of each layout."""
    from catalog.detect.cnn.synthetic import render_sample

    image = render_sample(seed=7).image[:320, :288]
    detector = CnnDetector(weights=DEFAULT_WEIGHTS, threads=1)
    base = replace(detector.config, flip_tta=True, tta_symmetries=2, tta_coarse_symmetries=1, bfloat16=False,
                   tile_px=128, margin_px=96, min_confidence=0.2)
    detector.config = replace(base, tile_width_px=128)
    squares = detector.detect(image, 0.5)
    detector.config = replace(base, tile_width_px=512)
    strips = detector.detect(image, 0.5)
    with ThreadPoolExecutor(max_workers=2) as pool:
        pooled = detector.detect(image, 0.5, executor=pool)
    assert len(squares) >= 5
    pd.testing.assert_frame_equal(strips, pooled)
    np.testing.assert_allclose(squares.to_numpy(), strips.to_numpy(), atol=1e-4)


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed weights (run `make train`)")
def test_all_symmetries_find_the_craters_of_one_pass_on_a_non_square_image() -> None:
    """Averaging over the 8 symmetries (transposes included) keeps the craters of a single pass in place."""
    from catalog.detect.cnn.synthetic import render_sample
    from catalog.detect.matching import match_detections

    image = render_sample(seed=2025).image[:256, :192]
    detector = CnnDetector(weights=DEFAULT_WEIGHTS, threads=1)
    detector.config = replace(detector.config, flip_tta=False, bfloat16=False)
    single = detector.detect(image, 0.5)
    detector.config = replace(detector.config, flip_tta=True, tta_levels=4, tta_symmetries=8, tta_coarse_symmetries=8)
    averaged = detector.detect(image, 0.5)
    assert list(averaged.columns) == list(COLUMNS)
    confident = single[single["confidence"] >= 0.7]
    assert len(confident) >= 5
    result = match_detections(averaged[list(COLUMNS[:3])].to_numpy(), averaged["confidence"].to_numpy(),
                              confident[list(COLUMNS[:3])].to_numpy())
    assert result.truth_matched.mean() >= 0.8


def test_symmetry_undo_of_a_batch_equals_undo_of_each_map() -> None:
    batch = torch.randn(3, 4, 5, 7)
    for sym in SYMMETRY_SETS[8]:
        assert torch.equal(sym.undo(batch.clone()), torch.stack([sym.undo(m.clone()) for m in batch]))
