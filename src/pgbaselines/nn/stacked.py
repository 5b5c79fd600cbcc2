"""K networks of one architecture as one: every seed's parameters in one (K, P) leaf, viewed per
parameter, and the per-seed linear layer of every stacked forward.

Seeds share no parameter, so the gradient of a sum of per-seed losses is each seed's own gradient.
One leaf rather than one per parameter: Adam, the norm clip and a soft target update run a handful
of element-wise kernels on one tensor per step instead of one set per parameter, with the same
arithmetic on every element.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch as th
from torch import nn
from torch.nn.utils import parameters_to_vector


class FlatParameters:
    """The parameters of K modules of one architecture as one (K, P) leaf, ``flat``: seed i's row
    is its ``parameters()`` flattened in order. ``views()`` are the (K, *shape) views of it, one per
    parameter in that order; ``names``, ``shapes`` and ``sizes`` describe them, ``columns`` maps a
    name to its slice of a row."""

    def __init__(self, modules: Sequence[nn.Module], device: th.device | str = "cpu") -> None:
        if not modules:
            raise ValueError("a stacked network needs at least one seed")
        self.k = len(modules)
        self.device = th.device(device)
        named = list(modules[0].named_parameters())
        self.names = [name for name, _ in named]
        self.shapes = [tuple(p.shape) for _, p in named]
        self.sizes = [math.prod(shape) for shape in self.shapes]
        ends = itertools.accumulate(self.sizes)
        self.columns = {name: slice(end - size, end)
                        for name, size, end in zip(self.names, self.sizes, ends, strict=True)}
        rows = [parameters_to_vector([p.detach() for p in module.parameters()]).cpu() for module in modules]
        self.flat = th.stack(rows).to(self.device).requires_grad_(True)

    def views(self) -> list[th.Tensor]:
        """The (K, *shape) views of ``flat``, one per parameter (differentiable; in-place changes
        under ``no_grad`` write into ``flat``)."""
        # one split (its backward is one concatenation), not a slice per parameter
        chunks = th.split(self.flat, self.sizes, dim=1)
        return [chunk.view(self.k, *shape) for chunk, shape in zip(chunks, self.shapes, strict=True)]

    def named_views(self) -> dict[str, th.Tensor]:
        """``views()`` by parameter name (the names of ``named_parameters()``)."""
        return dict(zip(self.names, self.views(), strict=True))

    @th.no_grad()
    def write_row(self, index: int, module: nn.Module) -> None:
        """Copy seed ``index``'s weights into ``module``'s parameters: a copy, so the module does not
        follow the stacked weights through later updates."""
        for stacked, p in zip(self.views(), module.parameters(), strict=True):
            p.copy_(stacked[index].to(p.device))


def stacked_linear(x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """Each seed's ``nn.Linear``: x (K, N, in), weight (K, out, in), bias (K, out) → (K, N, out).

    A one-wide layer (out = 1: a value or Q head) is a product and a sum, not a matmul: CPU ``bmm``
    picks its kernel for a one-column product by the batch count, so seed k's output would depend
    on K, the number of seeds sharing the process."""
    if weight.shape[1] == 1:
        return (x * weight).sum(dim=-1, keepdim=True) + bias.unsqueeze(1)
    return th.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
