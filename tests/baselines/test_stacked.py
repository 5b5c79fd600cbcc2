"""``_stacked``: K networks' Adam on one flat leaf is, seed by seed and given the same gradients,
each seed's own ``torch.optim.Adam`` bit for bit (the same element-wise operations in the same
order), its state goes back to the seeds' optimisers and a stack resumes from them; the soft
target update is each seed's lerp."""

from __future__ import annotations

import pytest
import torch as th

from pgbaselines.baselines._nets import StateActionMLP
from pgbaselines.baselines._stacked import StackedAdam, StackedStateActionMLP

K, N, OBS, ACT = 3, 32, 5, 2


def _seeds() -> tuple[list[StateActionMLP], list[th.optim.Adam]]:
    th.manual_seed(0)
    nets = [StateActionMLP(OBS, ACT, (8, 6)) for _ in range(K)]
    for net in nets:  # a non-zero output layer, so every parameter gets a gradient
        th.nn.init.normal_(net.out.weight, std=0.5)
    return nets, [th.optim.Adam(net.parameters(), lr=1e-2) for net in nets]


def _data() -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    g = th.Generator().manual_seed(1)
    return th.randn(K, N, OBS, generator=g), th.randn(K, N, ACT, generator=g), th.randn(K, N, generator=g)


def _loss(net: StackedStateActionMLP) -> th.Tensor:
    obs, actions, target = _data()
    return ((net(obs, actions) - target) ** 2).mean(dim=1).sum()


def _steps_both_ways(stacked: StackedStateActionMLP, adam: StackedAdam, nets: list[StateActionMLP],
                     opts: list[th.optim.Adam], steps: int) -> None:
    """``steps`` stacked Adam steps, and each seed's own torch Adam fed the same gradient rows."""
    for _ in range(steps):
        adam.step(_loss(stacked))
        grads = [th.split(row, stacked.sizes) for row in stacked.flat.grad]
        for net, opt, grad in zip(nets, opts, grads, strict=True):
            for p, g in zip(net.parameters(), grad, strict=True):
                p.grad = g.reshape(p.shape).clone()
            opt.step()


def _assert_seeds_equal(stacked: StackedStateActionMLP, adam: StackedAdam, nets: list[StateActionMLP],
                        opts: list[th.optim.Adam], steps: float) -> None:
    fresh, _ = _seeds()
    fresh_opts = [th.optim.Adam(n.parameters(), lr=1e-2) for n in fresh]
    for i in range(K):
        stacked.write_to(i, fresh[i])
        adam.write_to(i, fresh_opts[i])
        for a, b in zip(fresh[i].parameters(), nets[i].parameters(), strict=True):
            assert th.equal(a, b)
            sa, sb = fresh_opts[i].state[a], opts[i].state[b]
            assert float(sa["step"]) == float(sb["step"]) == steps
            assert th.equal(sa["exp_avg"], sb["exp_avg"]) and th.equal(sa["exp_avg_sq"], sb["exp_avg_sq"])


def test_stacked_adam_is_each_seeds_torch_adam_bit_for_bit_and_resumes_from_them() -> None:
    nets, opts = _seeds()
    stacked = StackedStateActionMLP(nets)
    adam = StackedAdam(stacked, opts)
    _steps_both_ways(stacked, adam, nets, opts, 4)
    _assert_seeds_equal(stacked, adam, nets, opts, 4.0)
    # a stack built from optimisers with state (a resumed cell) goes on from their moments
    again = StackedStateActionMLP(nets)
    resumed = StackedAdam(again, opts)
    _steps_both_ways(again, resumed, nets, opts, 3)
    _assert_seeds_equal(again, resumed, nets, opts, 7.0)


def test_soft_update_is_each_seeds_lerp() -> None:
    nets, _ = _seeds()
    source = StackedStateActionMLP(nets)
    th.manual_seed(5)
    target = StackedStateActionMLP([StateActionMLP(OBS, ACT, (8, 6)) for _ in range(K)])
    want = [p.detach() * (1 - 0.25) + 0.25 * q.detach() for p, q in zip(target.params, source.params, strict=True)]
    target.soft_update_from(source, 0.25)
    for got, expected in zip(target.params, want, strict=True):
        th.testing.assert_close(got, expected, rtol=0, atol=1e-7)


def test_fresh_optimisers_stay_fresh_until_a_step() -> None:
    nets, opts = _seeds()
    stacked = StackedStateActionMLP(nets)
    adam = StackedAdam(stacked, opts)
    adam.write_to(0, opts[0])
    assert not opts[0].state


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
