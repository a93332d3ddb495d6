"""The translator's optimiser: FusedAdam against torch's own Adam."""

from __future__ import annotations

import copy

import torch

from gsrl.optim import FusedAdam
from gsrl.translator import Translator


def test_fused_adam_steps_as_torchs_fused_adam_bit_for_bit():
    """FusedAdam's direct kernel call moves the weights exactly as torch's fused Adam.step does,
    through a changing learning rate, a member restart's zeroed moments and a state_dict round trip."""
    torch.manual_seed(0)
    ours = Translator(2, torch.tensor([-1.2, -0.07]), torch.tensor([0.6, 0.07]), hidden=16, members=3)
    theirs = copy.deepcopy(ours)
    mine = FusedAdam(ours.parameters(), lr=3e-3)
    ref = torch.optim.Adam(theirs.parameters(), lr=3e-3, fused=True)
    for step in range(12):
        for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
            a.grad = torch.randn_like(a)
            b.grad = a.grad.clone()
        lr = 3e-3 * (1 - step / 12)
        mine.param_groups[0]["lr"] = ref.param_groups[0]["lr"] = lr
        mine.step()
        ref.step()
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
