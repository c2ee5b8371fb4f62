"""The training loop's shortcuts give the values of the plain code, to the bit (the
evaluation's records stay reproducible across them)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from cellctl.training.fit import rows


def test_rows_is_indexing_by_the_numpy_array():
    x = torch.randn(50, 7, 3)
    idx = np.random.default_rng(0).permutation(40)[:32]
    assert torch.equal(rows(x, idx), x[idx])
    assert torch.equal(rows(x, idx.astype(np.int32)), x[idx])
    assert rows(x, np.zeros(0, np.int64)).shape == (0, 7, 3)


def _trained(foreach: bool) -> list[torch.Tensor]:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(4, 8, 5, stride=5), nn.ReLU(), nn.Flatten(),
                        nn.Linear(8 * 6 * 6, 1))
    optim = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-2, foreach=foreach)
    gen = torch.Generator().manual_seed(1)
    for _ in range(30):
        x, y = torch.randn(16, 4, 30, 30, generator=gen), torch.randn(16, 1, generator=gen)
        loss = torch.mean((net(x) - y) ** 2)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
    return [p.detach().clone() for p in net.parameters()]


def test_the_multi_tensor_adamw_of_fit_matches_the_per_parameter_loop_to_the_bit():
    for a, b in zip(_trained(foreach=True), _trained(foreach=False), strict=True):
        assert torch.equal(a, b)
