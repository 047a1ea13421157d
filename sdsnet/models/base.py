"""The inverse-dynamics model interface ``p(q, q̇) -> u``."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor, nn


class InverseModel(nn.Module, ABC):
    """An inverse-dynamics model ``u = p(q, q̇)`` of a plant with n states and m controls.

    Contract: ``forward(q, qdot)`` takes ``q: (B, n)`` and ``qdot: (B, n)`` (same dtype and device
    as the module's tensors) and returns ``u: (B, m)``, one row per batch element, each row
    depending only on its own inputs. Everything the model knows lives in its ``state_dict``
    (parameters and buffers), so a checkpoint restores it exactly. ``n`` and ``m`` are attributes.
    Learned models (later) add an online ``update``; the analytic model has nothing to learn.
    """

    n: int
    m: int

    @abstractmethod
    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        """``p(q, q̇)``: ``(B, m)``."""

    def num_units(self) -> int:
        """Number of parameters (learned models: units) the model holds."""
        return sum(t.numel() for t in self.state_dict().values())


class MixedInverse(InverseModel):
    """Batch element ``i`` uses ``models[choice[i]]`` (e.g. exact model for some cases, learned for others).

    ``choice: (B,)`` long tensor. Each model is evaluated on the whole batch and the rows are
    gathered, so every model must accept the full batch.
    """

    def __init__(self, models: list[InverseModel], choice: Tensor) -> None:
        super().__init__()
        if not models:
            raise ValueError("MixedInverse: needs at least one model")
        self.models = nn.ModuleList(models)
        self.n, self.m = models[0].n, models[0].m
        if choice.min() < 0 or choice.max() >= len(models):
            raise ValueError(f"MixedInverse: choice must be in [0, {len(models)}), got {choice.tolist()}")
        self.register_buffer("choice", choice.long(), persistent=False)

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        if len(self.models) == 1:
            return self.models[0](q, qdot)
        outs = torch.stack([model(q, qdot) for model in self.models])  # (K, B, m)
        index = self.choice.view(1, -1, 1).expand(1, -1, outs.shape[-1])
        return outs.gather(0, index).squeeze(0)
