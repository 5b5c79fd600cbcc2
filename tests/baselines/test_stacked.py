"""``_stacked``: K state-action MLPs as one; a seed goes back into its own network, the soft target
update is each seed's lerp and the hand-written TD gradient is autograd's. The stacked Adam and
the parameter store are ``pgbaselines.nn``'s (``tests/nn/``)."""

from __future__ import annotations

import pytest
import torch as th

from pgbaselines.baselines._nets import StateActionMLP
from pgbaselines.baselines._stacked import StackedStateActionMLP

K, N, OBS, ACT = 3, 32, 5, 2


def _seeds() -> list[StateActionMLP]:
    th.manual_seed(0)
    nets = [StateActionMLP(OBS, ACT, (8, 6)) for _ in range(K)]
    for net in nets:  # a non-zero output layer, so every parameter gets a gradient
        th.nn.init.normal_(net.out.weight, std=0.5)
    return nets


def _data() -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    g = th.Generator().manual_seed(1)
    return th.randn(K, N, OBS, generator=g), th.randn(K, N, ACT, generator=g), th.randn(K, N, generator=g)


def test_a_seed_goes_back_into_its_own_network_with_its_output_map() -> None:
    nets = _seeds()
    stacked = StackedStateActionMLP(nets)
    stacked.set_output_stats(th.tensor([0.5, 1.5, -2.0]), th.tensor([2.0, 3.0, 0.5]))
    th.manual_seed(7)
    own = StateActionMLP(OBS, ACT, (8, 6))
    stacked.write_to(1, own)
    obs, actions, _ = _data()
    th.testing.assert_close(own(obs[1], actions[1]), stacked(obs, actions)[1].detach(), rtol=1e-6, atol=1e-6)
    assert float(own.out_mean) == 1.5 and float(own.out_std) == 3.0


def test_soft_update_is_each_seeds_lerp() -> None:
    nets = _seeds()
    source = StackedStateActionMLP(nets)
    th.manual_seed(5)
    target = StackedStateActionMLP([StateActionMLP(OBS, ACT, (8, 6)) for _ in range(K)])
    want = [p.detach() * (1 - 0.25) + 0.25 * q.detach() for p, q in zip(target.views(), source.views(), strict=True)]
    target.soft_update_from(source, 0.25)
    for got, expected in zip(target.views(), want, strict=True):
        th.testing.assert_close(got, expected, rtol=0, atol=1e-7)


@pytest.mark.parametrize("act_dim", [ACT, 0])
def test_mse_gradient_by_hand_is_autograds(act_dim: int) -> None:
    th.manual_seed(2)
    nets = [StateActionMLP(OBS, act_dim, (8, 6)) for _ in range(K)]
    for net in nets:
        th.nn.init.normal_(net.out.weight, std=0.5)
    stacked = StackedStateActionMLP(nets)
    stacked.out_mean.copy_(th.tensor([0.0, 1.5, -2.0]))  # a Pop-Art map that is not the identity
    stacked.out_std.copy_(th.tensor([1.0, 3.0, 0.5]))
    obs, actions, target = _data()
    actions = actions[..., :act_dim] if act_dim else None
    losses, grad = stacked.mse_gradient(obs, actions, target)
    want = ((stacked(obs, actions) - target) ** 2).mean(dim=1)
    (want_grad,) = th.autograd.grad(want.sum(), stacked.flat)
    th.testing.assert_close(losses, want.detach(), rtol=1e-6, atol=1e-6)
    th.testing.assert_close(grad, want_grad, rtol=1e-5, atol=1e-6)
    for block in th.split(grad, stacked.sizes, dim=1):  # every parameter reached, in every seed
        assert bool((block != 0).any(dim=1).all())
