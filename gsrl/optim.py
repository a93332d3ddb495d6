"""The translator's optimiser: Adam through PyTorch's fused CPU kernel, without per-step bookkeeping."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch


class FusedAdam(torch.optim.Adam):
    """PyTorch's fused CPU Adam stepped by one direct kernel call. ``Optimizer.step``'s per-call
    bookkeeping (hooks, grouping by device, the step counters' ``_foreach_add_``) cost more than the
    kernel on the translator's 8 small tensors. Same kernel, arguments and state, so the same weights
    bit for bit (tests/test_adaptation.py); one param group, every parameter with a gradient."""

    def __init__(self, params: Any, lr: float):
        super().__init__(params, lr=lr, fused=True)

    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """Adam.step's fused path; the first step (empty state) and closures go through torch's own."""
        if closure is not None or not self.state:
            return super().step(closure)
        group = self.param_groups[0]
        params = group["params"]
        states = [self.state[p] for p in params]
        steps = [s["step"] for s in states]
        beta1, beta2 = group["betas"]
        with torch.no_grad():
            for step in steps:
                step.add_(1)
            torch._fused_adam_(
                params,
                [p.grad for p in params],
                [s["exp_avg"] for s in states],
                [s["exp_avg_sq"] for s in states],
                [],
                steps,
                amsgrad=False,
                lr=group["lr"],
                beta1=beta1,
                beta2=beta2,
                weight_decay=group["weight_decay"],
                eps=group["eps"],
                maximize=group["maximize"],
                grad_scale=None,
                found_inf=None,
            )
        return None
