"""Tests of gym_drex/fit/export.py: the ONNX graph against torch."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gym_drex.fit.export import check_parity, to_onnx  # noqa: E402
from gym_drex.fit.reward_net import RewardEnsemble, RewardNet  # noqa: E402


def _linear_ensemble(size: float) -> RewardEnsemble:
    torch.manual_seed(0)
    nets = [RewardNet(3, hidden=(256, 256), output="linear") for _ in range(3)]
    with torch.no_grad():
        for net in nets:
            for p in net.parameters():
                p.mul_(size)
    return RewardEnsemble(nets)


def test_parity_scales_with_the_reward():
    """Float32 rounding grows with an unbounded net's reward: a tolerance relative to it
    passes a faithful export whose absolute error is above 1e-5."""
    model = _linear_ensemble(6.0)
    obs = np.random.default_rng(0).normal(size=(200, 3)).astype(np.float32) * 3
    with torch.no_grad():
        size = float(model(torch.as_tensor(obs), None).abs().max())
    assert size > 50
    diff = check_parity(model, to_onnx(model, {}), obs)
    assert 1e-5 < diff <= 1e-5 + 1e-5 * size  # an absolute 1e-5 would have refused it


def test_parity_catches_a_wrong_graph():
    model = _linear_ensemble(1.0)
    proto = to_onnx(model, {})
    obs = np.ones((4, 3), np.float32)
    with pytest.raises(RuntimeError, match=r"differs from torch by .* the largest reward"):
        check_parity(model, proto, obs, scale=2.0)  # torch side doubled: not the graph
