"""The optimisation loop of a stage that refits part of a trained network's head, body frozen (``cnn.native_size``)."""
from __future__ import annotations

from collections.abc import Callable, Iterable

import torch


def fit_parameters(parameters: Iterable[torch.nn.Parameter], batch_loss: Callable[[], torch.Tensor], steps: int,
                   lr: float, loss_name: str) -> dict:
    """``steps`` AdamW steps (no weight decay; one-cycle schedule to ``lr``, 10 % warm-up) of ``parameters`` on
    ``batch_loss()``, which draws a batch and returns its loss. Returns ``{"steps_run", "history"}``, the history
    holding the mean loss (under ``loss_name``) every 100 steps and at the last one."""
    opt = torch.optim.AdamW(list(parameters), lr=lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(steps, 1), pct_start=0.1)
    history, running = [], []
    for step in range(steps):
        loss = batch_loss()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if (step + 1) % 100 == 0 or step + 1 == steps:
            history.append({"step": step + 1, loss_name: sum(running) / len(running)})
            running = []
    return {"steps_run": steps, "history": history}
