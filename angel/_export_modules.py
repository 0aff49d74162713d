"""The modules :mod:`angel.export` builds: plain TorchScript-able ``nn.Module`` classes.

This file has no ``from __future__ import annotations``: TorchScript reads the annotations of a
module's attributes and ``forward`` as real types, and cannot resolve them as strings.
"""

from typing import List, Mapping, Sequence

import torch
from torch import nn

__all__ = ["Part", "Single", "Modular"]

_ACTS = {"sigmoid": nn.Sigmoid, "tanh": nn.Tanh, "relu": nn.ReLU, "linear": nn.Identity}


def _act(name: str) -> nn.Module:
    if name == "softmax":
        return nn.Softmax(dim=-1)
    return _ACTS[name]()


class Part(nn.Module):
    """Columns of the row, block means where reduced, then Linear + activation layers."""

    index: torch.Tensor
    reduce: torch.Tensor

    def __init__(self, name: str, reduced: bool, layers: Sequence[int], activations: Sequence[str], hidden_only: bool,
                 tensors: Mapping[str, torch.Tensor]) -> None:
        super().__init__()
        n = name
        self.register_buffer("index", tensors[f"{n}.index"].to(torch.int64).contiguous())
        self.reduced = reduced
        self.register_buffer("reduce", tensors[f"{n}.reduce"].float().contiguous() if self.reduced
                             else torch.zeros(0, 0))
        mods: list[nn.Module] = []
        depth = len(layers) - 1
        for l in range(max(0, depth - 1 if hidden_only else depth)):
            lin = nn.Linear(layers[l], layers[l + 1])
            with torch.no_grad():
                lin.weight.copy_(tensors[f"{n}.w{l}"].float())
                lin.bias.copy_(tensors[f"{n}.b{l}"].float())
            mods += [lin, _act(activations[l])]
        self.mlp = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.index_select(x, 1, self.index)
        if self.reduced:
            h = torch.matmul(h, self.reduce)
        out: torch.Tensor = self.mlp(h)
        return out


class Single(nn.Module):
    def __init__(self, part: Part) -> None:
        super().__init__()
        self.part = part

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.part(x.to(torch.float32))
        return out


class Modular(nn.Module):
    """FeNNs (and additional raw columns) concatenated, then the Task Net."""

    def __init__(self, parts: List[Part], task: Part) -> None:
        super().__init__()
        self.parts = nn.ModuleList(parts)
        self.task = task

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(torch.float32)
        outs: List[torch.Tensor] = []
        for p in self.parts:
            outs.append(p(x))
        y: torch.Tensor = self.task(torch.cat(outs, dim=1))
        return y
