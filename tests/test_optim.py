"""The translator's optimiser: FusedAdam against torch's own Adam, with torch's private kernel and without."""

from __future__ import annotations

import copy
import logging
from collections.abc import Callable

import pytest
import torch
import torch.optim.adam as torch_adam  # by name: torch.optim hides its submodule

from gsrl.fastpaths import fast_paths, forget
from gsrl.optim import FusedAdam, clip_member_gradients, direct_fused_adam
from gsrl.translator import Translator

REAL_KERNEL = torch._fused_adam_


@pytest.fixture
def redecide():
    """Fast-path decisions made afresh for this test's torch, and again for the next test's."""
    forget()
    yield
    forget()


def _translators() -> tuple[Translator, Translator]:
    """Two copies of a small translator: one for FusedAdam, one for torch's Adam."""
    torch.manual_seed(0)
    ours = Translator(2, torch.tensor([-1.2, -0.07]), torch.tensor([0.6, 0.07]), hidden=16, members=3)
    return ours, copy.deepcopy(ours)


def _step_both(mine: torch.optim.Optimizer, ref: torch.optim.Optimizer, ours: Translator, theirs: Translator):
    """The same random gradients into both, and one step of each."""
    for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
        a.grad = torch.randn_like(a)
        b.grad = a.grad.clone()
    mine.step()
    ref.step()


def _torch_whose_kernel_is(monkeypatch: pytest.MonkeyPatch, kernel: Callable | None) -> list[list]:
    """Simulate a torch whose ``torch._fused_adam_`` is ``kernel`` (None: gone), while its own
    Adam(fused=True) still reaches today's kernel (as if renamed); returns the list to which each of
    torch's own fused steps appends the parameters it moved."""
    public = torch_adam._fused_adam
    calls: list[list] = []

    def own_step(params, *args, **kwargs):
        calls.append(params)
        with monkeypatch.context() as patch:
            patch.setattr(torch, "_fused_adam_", REAL_KERNEL, raising=False)
            return public(params, *args, **kwargs)

    monkeypatch.setattr(torch_adam, "_fused_adam", own_step)
    if kernel is None:
        monkeypatch.delattr(torch, "_fused_adam_")
    else:
        monkeypatch.setattr(torch, "_fused_adam_", kernel)
    return calls


def _steps_of(model: Translator, own_steps: list[list]) -> int:
    """How many of torch's own fused steps moved ``model``'s weights."""
    first = next(model.parameters())
    return sum(any(p is first for p in params) for params in own_steps)


def test_fused_adam_steps_as_torchs_fused_adam_bit_for_bit():
    """FusedAdam's direct kernel call moves the weights exactly as torch's fused Adam.step does,
    through a changing learning rate, a member restart's zeroed moments and a state_dict round trip."""
    ours, theirs = _translators()
    mine = FusedAdam(ours.parameters(), lr=3e-3)
    ref = torch.optim.Adam(theirs.parameters(), lr=3e-3, fused=True)
    for step in range(12):
        lr = 3e-3 * (1 - step / 12)
        mine.param_groups[0]["lr"] = ref.param_groups[0]["lr"] = lr
        _step_both(mine, ref, ours, theirs)
        if step == 4:  # a restart zeroes one member's moments in both
            for opt, model in ((mine, ours), (ref, theirs)):
                for p in model.parameters():
                    opt.state[p]["exp_avg"][1] = 0.0
                    opt.state[p]["exp_avg_sq"][1] = 0.0
        if step == 8:  # a checkpoint round trip replaces the state's tensors
            mine.load_state_dict(copy.deepcopy(mine.state_dict()))
    for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
        assert torch.equal(a, b)
    assert mine.state_dict()["state"][0]["step"] == ref.state_dict()["state"][0]["step"] == 12


def test_fused_adam_calls_the_kernel_directly_where_torch_has_it(monkeypatch, redecide):
    """With today's kernel the probe passes and only the first step (which makes the state) goes
    through torch's own Adam.step."""
    own_steps = _torch_whose_kernel_is(monkeypatch, REAL_KERNEL)
    ours, _ = _translators()
    mine = FusedAdam(ours.parameters(), lr=1e-3)
    for _ in range(5):
        for p in ours.parameters():
            p.grad = torch.randn_like(p)
        mine.step()
    assert direct_fused_adam() and fast_paths()["fused_adam"]
    assert _steps_of(ours, own_steps) == 1


def _counts_steps_itself(params, grads, avgs, avg_sqs, max_avg_sqs, steps, **kwargs):
    """A kernel that changed meaning: it advances the step counts itself (Adam.step would then not)."""
    for step in steps:
        step.add_(1)
    return REAL_KERNEL(params, grads, avgs, avg_sqs, max_avg_sqs, steps, **kwargs)


def _another_signature(*args, **kwargs):
    raise TypeError("_fused_adam_() got an unexpected keyword argument 'grad_scale'")


@pytest.mark.parametrize(
    "kernel", [None, _another_signature, _counts_steps_itself], ids=["gone", "raises", "changed"]
)
def test_fused_adam_falls_back_to_torchs_own_step(monkeypatch, redecide, caplog, kernel):
    """Where the private kernel is gone, raises or computes something else, every FusedAdam step is
    torch's own Adam(fused=True) step: the same weights bit for bit, and a warning says so."""
    own_steps = _torch_whose_kernel_is(monkeypatch, kernel)
    ours, theirs = _translators()
    mine = FusedAdam(ours.parameters(), lr=3e-3)
    ref = torch.optim.Adam(theirs.parameters(), lr=3e-3, fused=True)
    with caplog.at_level(logging.WARNING, logger="gsrl.fastpaths"):
        for _ in range(6):
            _step_both(mine, ref, ours, theirs)
    for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
        assert torch.equal(a, b)
    assert not fast_paths()["fused_adam"]
    assert _steps_of(ours, own_steps) == _steps_of(theirs, own_steps) == 6
    assert "fast path fused_adam is off" in caplog.text


def test_clip_member_gradients_scales_only_the_members_above_the_limit():
    """Each member's gradient over all parameters is scaled to norm ``limit`` where larger, keeping
    its direction; a member within it is left bit for bit."""
    gen = torch.Generator().manual_seed(0)
    grads = [torch.randn(3, 4, 2, generator=gen), torch.randn(3, 2, generator=gen)]
    norms = torch.stack([g.flatten(1).pow(2).sum(1) for g in grads]).sum(0).sqrt()
    wanted = torch.tensor([0.5, 100.0, 2.0])  # within, runaway, just above
    grads = [g * (wanted / norms).view(-1, *([1] * (g.dim() - 1))) for g in grads]
    params = [torch.zeros_like(g, requires_grad=True) for g in grads]
    for p, g in zip(params, grads, strict=True):
        p.grad = g.clone()
    clip_member_gradients(params, 1.0)
    after = torch.stack([p.grad.flatten(1).pow(2).sum(1) for p in params]).sum(0).sqrt()
    torch.testing.assert_close(after, torch.tensor([0.5, 1.0, 1.0]))
    for p, g in zip(params, grads, strict=True):
        assert torch.equal(p.grad[0], g[0])
        torch.testing.assert_close(p.grad[1:], g[1:] / wanted[1:].view(-1, *([1] * (g.dim() - 1))))
