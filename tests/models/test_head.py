"""The score head's ceiling: no spike pattern reaches above it, and the pattern that fires exactly the
positively weighted channels reaches it."""

import torch

from sbmvtrack.models.head import SpikingCenterHead, score_logit_ceiling


def test_score_logit_ceiling_bounds_every_spike_pattern_and_is_reached():
    torch.manual_seed(0)
    head = SpikingCenterHead(cin=16, channels=64)
    torch.nn.init.normal_(head.score.out.weight, std=0.5)
    out = head.score.out
    ceiling = score_logit_ceiling(head)
    levels = torch.randint(0, 5, (512, out.in_channels, 1, 1)).float() / 4  # NI-LIF levels, D = 4
    assert out(levels).max().item() <= ceiling + 1e-6
    best = (out.weight[0] > 0).float().unsqueeze(0)  # the positively weighted channels at full rate
    assert abs(out(best).item() - ceiling) < 1e-5
