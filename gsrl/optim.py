"""The translator's optimiser: Adam through PyTorch's fused CPU kernel, without per-step bookkeeping."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from gsrl.fastpaths import fast_path, require_equal


class FusedAdam(torch.optim.Adam):
    """PyTorch's fused CPU Adam stepped by one direct kernel call. ``Optimizer.step``'s per-call
    bookkeeping (hooks, grouping by device, the step counters' ``_foreach_add_``) cost more than the
    kernel on the translator's 8 small tensors. Same kernel, arguments and state, so the same weights
    bit for bit (tests/test_optim.py); one param group, every parameter with a gradient. Where
    the private kernel is gone or changed (see :func:`direct_fused_adam`), torch's own fused step."""

    def __init__(self, params: Any, lr: float):
        super().__init__(params, lr=lr, fused=True)

    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """Adam.step's fused path; the first step (empty state) and closures go through torch's own."""
        if closure is not None or not self.state or not direct_fused_adam():
            return super().step(closure)
        fused_step(self)
        return None


def fused_step(optimiser: torch.optim.Adam) -> None:
    """One step of a fused Adam's first param group by a direct ``torch._fused_adam_`` call (its state
    must exist: torch's own first step makes it)."""
    group = optimiser.param_groups[0]
    params = group["params"]
    states = [optimiser.state[p] for p in params]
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


@fast_path("fused_adam")
def direct_fused_adam() -> bool:
    """The private kernel called directly moves two tiny tensors through three steps exactly as
    ``torch.optim.Adam(fused=True).step`` does: the same weights, moments and step counts."""
    gen = torch.Generator().manual_seed(0)
    ours = [torch.randn(3, 2, generator=gen).requires_grad_(), torch.randn(2, generator=gen).requires_grad_()]
    theirs = [p.detach().clone().requires_grad_() for p in ours]
    mine, ref = (torch.optim.Adam(ps, lr=1e-2, fused=True) for ps in (ours, theirs))
    for step in range(3):
        for a, b in zip(ours, theirs):
            a.grad = torch.randn(a.shape, generator=gen)
            b.grad = a.grad.clone()
        if step:
            fused_step(mine)
        else:
            mine.step()  # makes the state
        ref.step()
    for a, b in zip(ours, theirs):
        require_equal(a, b, "torch._fused_adam_'s step")
        for key in ("step", "exp_avg", "exp_avg_sq"):
            require_equal(mine.state[a][key], ref.state[b][key], f"torch._fused_adam_'s {key}")
    return True


@torch.no_grad()
def clip_member_gradients(params: list[torch.Tensor], limit: float) -> None:
    """Scale each member's gradient (the parameters' first dimension) down to norm ``limit`` where it
    is larger: one member's runaway step cannot throw its fit away, and the others are untouched."""
    norms = torch.stack([p.grad.flatten(1).pow(2).sum(1) for p in params]).sum(0).sqrt()
    scale = (limit / norms.clamp_min(1e-12)).clamp(max=1.0)
    for p in params:
        p.grad.mul_(scale.view(-1, *([1] * (p.grad.dim() - 1))))
