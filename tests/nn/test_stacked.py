"""``nn.stacked``: the (K, P) leaf holds each seed's parameters in ``parameters()`` order, its views
are views (a write through one lands in the leaf), a row goes back into a module; the stacked linear
layer is each seed's ``nn.Linear``, and a one-wide layer gives seed k the same bits whatever K is."""

from __future__ import annotations

import pytest
import torch as th
from torch import nn
from torch.nn.utils import parameters_to_vector

from pgbaselines.nn.stacked import FlatParameters, stacked_linear

K = 3


def _nets(seed: int = 0) -> list[nn.Module]:
    th.manual_seed(seed)
    return [nn.Sequential(nn.Linear(5, 8), nn.Tanh(), nn.Linear(8, 1)) for _ in range(K)]


def test_the_leaf_is_each_seeds_parameters_in_order_and_its_views_write_into_it() -> None:
    nets = _nets()
    stack = FlatParameters(nets)
    assert stack.flat.is_leaf and stack.flat.requires_grad and stack.flat.shape == (K, 5 * 8 + 8 + 8 + 1)
    assert stack.names == [n for n, _ in nets[0].named_parameters()]
    for i, net in enumerate(nets):
        assert th.equal(stack.flat[i].detach(), parameters_to_vector(net.parameters()).detach())
        for name, p in net.named_parameters():
            assert th.equal(stack.named_views()[name][i].detach(), p.detach())
            assert th.equal(stack.flat[i, stack.columns[name]].detach(), p.detach().reshape(-1))
    with th.no_grad():
        stack.named_views()["2.bias"].fill_(7.0)
    assert bool((stack.flat[:, -1] == 7.0).all())


def test_a_row_goes_back_into_a_module_as_a_copy() -> None:
    stack = FlatParameters(_nets())
    other = _nets(seed=1)[0]
    stack.write_row(2, other)
    assert th.equal(parameters_to_vector(other.parameters()).detach(), stack.flat[2].detach())
    with th.no_grad():
        stack.flat.add_(1.0)
    assert not th.equal(parameters_to_vector(other.parameters()).detach(), stack.flat[2].detach())


def test_no_seed_is_refused() -> None:
    with pytest.raises(ValueError, match="at least one seed"):
        FlatParameters([])


@pytest.mark.parametrize("out", [4, 1])
def test_the_stacked_linear_layer_is_each_seeds_linear(out: int) -> None:
    gen = th.Generator().manual_seed(0)
    layers = [nn.Linear(6, out) for _ in range(K)]
    x = th.randn(K, 10, 6, generator=gen)
    weight = th.stack([layer.weight.detach() for layer in layers])
    bias = th.stack([layer.bias.detach() for layer in layers])
    got = stacked_linear(x, weight, bias)
    for i, layer in enumerate(layers):
        th.testing.assert_close(got[i], layer(x[i]).detach(), rtol=1e-6, atol=1e-6)


def test_a_one_wide_layer_gives_a_seed_the_same_bits_whatever_k() -> None:
    gen = th.Generator().manual_seed(1)
    x = th.randn(7, 64, 33, generator=gen)
    weight, bias = th.randn(7, 1, 33, generator=gen), th.randn(7, 1, generator=gen)
    together = stacked_linear(x, weight, bias)
    for i in range(7):
        alone = stacked_linear(x[i:i + 1], weight[i:i + 1], bias[i:i + 1])
        assert th.equal(alone[0], together[i])
