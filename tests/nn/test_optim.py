"""``nn.optim``: the stacked Adam's row i is, given the same gradients, seed i's own
``torch.optim.Adam`` bit for bit (the same element-wise operations in the same order); its state
goes back into the seeds' optimisers and a stack resumes from them; an idle seed is left as it
was; the per-seed clip is ``clip_grad_norm_`` of each seed's gradients."""

from __future__ import annotations

import pytest
import torch as th
from torch import nn

from pgbaselines.nn.optim import StackedAdam, clip_grad_norm_per_seed
from pgbaselines.nn.stacked import FlatParameters

K = 3


def _seeds() -> tuple[list[nn.Module], list[th.optim.Adam]]:
    th.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(5, 8), nn.Tanh(), nn.Linear(8, 1)) for _ in range(K)]
    return nets, [th.optim.Adam(net.parameters(), lr=1e-2) for net in nets]


def _stacks(nets: list[nn.Module], layout: str) -> list[th.Tensor]:
    """The seeds' parameters stacked: one (K, P) leaf, or one (K, *shape) leaf per parameter."""
    if layout == "flat":
        return [FlatParameters(nets).flat]
    return [th.stack([p.detach() for p in ps]).clone().requires_grad_(True)
            for ps in zip(*(net.parameters() for net in nets), strict=True)]


def _rows(stacks: list[th.Tensor], index: int) -> th.Tensor:
    return th.cat([s[index].detach().reshape(-1) for s in stacks])


def _steps_both_ways(stacks: list[th.Tensor], adam: StackedAdam, nets: list[nn.Module],
                     opts: list[th.optim.Adam], steps: int, seed: int) -> None:
    """``steps`` stacked Adam steps on random gradients, and each seed's own torch Adam fed its rows."""
    gen = th.Generator().manual_seed(seed)
    for _ in range(steps):
        adam.zero_grad()
        for s in stacks:
            s.grad = th.randn(s.shape, generator=gen)
        adam.step()
        for i, (net, opt) in enumerate(zip(nets, opts, strict=True)):
            grad = th.cat([s.grad[i].reshape(-1) for s in stacks]).split([p.numel() for p in net.parameters()])
            for p, g in zip(net.parameters(), grad, strict=True):
                p.grad = g.reshape(p.shape).clone()
            opt.step()


def _assert_seeds_equal(stacks: list[th.Tensor], adam: StackedAdam, nets: list[nn.Module],
                        opts: list[th.optim.Adam], steps: float) -> None:
    fresh, _ = _seeds()
    for i in range(K):
        own = th.nn.utils.parameters_to_vector(nets[i].parameters()).detach()
        assert th.equal(_rows(stacks, i), own)
        written = th.optim.Adam(fresh[i].parameters(), lr=1e-2)
        adam.write_seed_state(i, written)
        for a, b in zip(fresh[i].parameters(), nets[i].parameters(), strict=True):
            sa, sb = written.state[a], opts[i].state[b]
            assert float(sa["step"]) == float(sb["step"]) == steps and sa["step"].dtype == sb["step"].dtype
            assert th.equal(sa["exp_avg"], sb["exp_avg"]) and th.equal(sa["exp_avg_sq"], sb["exp_avg_sq"])


@pytest.mark.parametrize("layout", ["flat", "per-parameter"])
def test_each_row_is_its_seeds_torch_adam_bit_for_bit_and_resumes_from_them(layout: str) -> None:
    nets, opts = _seeds()
    stacks = _stacks(nets, layout)
    adam = StackedAdam.resuming(stacks, opts)
    assert (adam.lr, adam.betas, adam.eps) == (1e-2, (0.9, 0.999), 1e-8)
    _steps_both_ways(stacks, adam, nets, opts, 4, seed=1)
    _assert_seeds_equal(stacks, adam, nets, opts, 4.0)
    # a stack built from optimisers with state (a resumed cell) goes on from their moments
    again = _stacks(nets, layout)
    resumed = StackedAdam.resuming(again, opts)
    _steps_both_ways(again, resumed, nets, opts, 3, seed=2)
    _assert_seeds_equal(again, resumed, nets, opts, 7.0)


def test_fresh_optimisers_stay_fresh_until_a_step() -> None:
    nets, opts = _seeds()
    adam = StackedAdam.resuming([FlatParameters(nets).flat], opts)
    adam.write_seed_state(0, opts[0])
    assert not opts[0].state


def test_optimisers_it_cannot_reproduce_are_refused() -> None:
    nets, opts = _seeds()
    flat = FlatParameters(nets).flat
    with pytest.raises(ValueError, match="weight_decay"):
        StackedAdam.resuming([flat], [th.optim.Adam(net.parameters(), weight_decay=0.1) for net in nets])
    opts[1].param_groups[0]["lr"] = 0.5
    with pytest.raises(ValueError, match="share"):
        StackedAdam.resuming([flat], opts)


def test_an_idle_seed_is_left_as_it_was_and_the_others_step_as_if_alone() -> None:
    gen = th.Generator().manual_seed(0)
    start = th.randn(3, 4096, generator=gen)
    grads = [th.randn(3, 4096, generator=gen) for _ in range(3)]
    grads[1][1] = float("nan")  # seed 1's gradient turns NaN at the second step: it is idle from then on
    stacked = start.clone().requires_grad_(True)
    adam = StackedAdam([stacked], lr=1e-2)
    for step, g in enumerate(grads):
        stacked.grad = g.clone()
        adam.step(th.tensor([True, step == 0, True]))
    alone = []
    for seed in (0, 2):
        row = start[seed:seed + 1].clone().requires_grad_(True)
        own = StackedAdam([row], lr=1e-2)
        for g in grads:
            row.grad = g[seed:seed + 1].clone()
            own.step(th.tensor([True]))
        alone.append(row.detach())
    assert th.equal(stacked.detach()[0], alone[0][0]) and th.equal(stacked.detach()[2], alone[1][0])
    once = start[1:2].clone().requires_grad_(True)
    first = StackedAdam([once], lr=1e-2)
    once.grad = grads[0][1:2].clone()
    first.step(th.tensor([True]))
    assert th.equal(stacked.detach()[1], once.detach()[0])  # after its one step, untouched
    assert th.equal(adam.exp_avg[0][1], first.exp_avg[0][0]) and adam.steps.tolist() == [3, 1, 3]


def test_seeds_at_different_step_counts_each_take_their_own_step() -> None:
    """Seed 0 sat out the first step; at the second both step, each with its own bias correction."""
    gen = th.Generator().manual_seed(3)
    start = th.randn(2, 64, generator=gen)
    grads = [th.randn(2, 64, generator=gen) for _ in range(2)]
    stacked = start.clone().requires_grad_(True)
    adam = StackedAdam([stacked], lr=1e-2)
    for active, g in zip(([False, True], [True, True]), grads, strict=True):
        stacked.grad = g.clone()
        adam.step(th.tensor(active))
    for seed, taken in ((0, grads[1:]), (1, grads)):
        row = start[seed].clone().requires_grad_(True)
        own = th.optim.Adam([row], lr=1e-2, eps=1e-5)
        for g in taken:
            row.grad = g[seed].clone()
            own.step()
        th.testing.assert_close(stacked.detach()[seed], row.detach(), rtol=0, atol=1e-7)
    assert adam.steps.tolist() == [1, 2]


def test_per_seed_clipping_is_clip_grad_norm_of_each_seed() -> None:
    gen = th.Generator().manual_seed(4)
    shapes = [(K, 6, 5), (K, 6)]
    grads = [th.randn(shape, generator=gen) for shape in shapes]
    for g, scale in zip(grads, (1.0, 3.0), strict=True):
        g.mul_(th.tensor([0.01, 1.0, 10.0]).view(K, *([1] * (g.dim() - 1))) * scale)  # one seed under the limit
    stacks = [th.zeros(shape, requires_grad=True) for shape in shapes]
    for s, g in zip(stacks, grads, strict=True):
        s.grad = g.clone()
    norms = clip_grad_norm_per_seed(stacks, max_norm=0.5)
    for i in range(K):
        own = [th.zeros(shape[1:], requires_grad=True) for shape in shapes]
        for p, g in zip(own, grads, strict=True):
            p.grad = g[i].clone()
        norm = th.nn.utils.clip_grad_norm_(own, max_norm=0.5)
        assert th.equal(norms[i], norm)
        for s, p in zip(stacks, own, strict=True):
            assert th.equal(s.grad[i], p.grad)
    assert float(norms[0]) < 0.5 < float(norms[1])
    assert th.equal(stacks[0].grad[0], grads[0][0])  # a seed under the limit keeps its gradient
