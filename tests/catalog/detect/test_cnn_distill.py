"""Self-distillation of the test-time augmentation: teacher average, soft-target loss, training stage."""
from __future__ import annotations

import numpy as np
import torch
from test_cnn_train import noise_sampler

from catalog.detect.cnn.distill import TtaTeacher, distill_loss
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.tta import SYMMETRY_SETS
from catalog.detect.train import TrainConfig, distill_network


def _net() -> CraterNet:
    torch.manual_seed(3)
    return CraterNet(ModelConfig()).eval()


def test_teacher_averages_the_undone_symmetry_outputs() -> None:
    net, x = _net(), torch.randn(3, 1, 32, 48)
    with torch.inference_mode():
        expected = torch.stack([s.undo(net(s.apply(x))) for s in SYMMETRY_SETS[4]]).mean(0)
        assert torch.allclose(TtaTeacher(net, 1)(x), net(x), atol=1e-4, rtol=1e-4)
        assert torch.allclose(TtaTeacher(net, 4)(x), expected, atol=1e-4, rtol=1e-4)


def test_distill_loss_is_zero_at_the_teacher_and_grows_away_from_it() -> None:
    teacher = torch.randn(2, 4, 16, 16)
    peaks = torch.tensor(5.0)
    at_teacher, parts = distill_loss(teacher.clone(), teacher, peaks)
    assert abs(at_teacher.item()) < 1e-4 and set(parts) == {"distill_heat", "distill_regression"}
    moved = teacher.clone()
    moved[:, 0] += 1.0
    moved[:, 1] += 0.5
    loss, parts = distill_loss(moved, teacher, peaks)
    assert parts["distill_heat"] > 1e-3 and abs(parts["distill_regression"] - 0.5 / 3.0) < 1e-4
    assert loss.item() > at_teacher.item()


def test_distillation_stage_moves_a_copy_of_the_teacher_and_is_seeded() -> None:
    torch.set_num_threads(1)
    teacher = _net()
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    config = TrainConfig(batch=2, distill_steps=3, distill_symmetries=2)
    (student, log), (again, _) = (distill_network(teacher, noise_sampler(1), config) for _ in range(2))
    assert log["steps_run"] == 3 and np.isfinite(log["history"][-1]["distill_heat"]) and not student.training
    assert all(torch.equal(before[k], v) for k, v in teacher.state_dict().items())  # the teacher is left as it was
    assert not torch.equal(student.state_dict()["heatmap.weight"], before["heatmap.weight"])
    for a, b in zip(student.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)
