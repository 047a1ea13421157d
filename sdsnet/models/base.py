"""The inverse-dynamics model interface ``p(q, q̇) -> u``."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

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


INPUT_KINDS = ("affine", "generic")


def check_hyper(ok: bool, key: str, value: object, allowed: str) -> None:
    """Raise ``ValueError`` naming ``network.<key>``, the value and the allowed range unless ``ok``."""
    if not ok:
        raise ValueError(f"network.{key}={value!r} is out of range; allowed: {allowed}")


class LearnedInverse(InverseModel):
    """An inverse-dynamics model learnt online from action–response pairs ``(q, q̇, u)`` (SPEC §2.6).

    Constructor contract (sizes known only at runtime are passed by ``instantiate``):
    ``__init__(n, m, region_low, region_high, input="affine", seed=0, **hyper)``.

    * ``region_low`` / ``region_high``: ``n`` floats, the operating region of ``q`` the model covers
      (grids, tilings and initial prototypes are laid over it);
    * ``input="affine"``: the structural prior that ``p`` is affine in ``q̇``,
      ``u = P(q) q̇ + s(q)`` with local models over ``q`` only; ``input="generic"``: a generic
      function of ``(q, q̇)`` (``qdot_scale`` sets the range of ``q̇`` it covers, ±qdot_scale);
    * ``seed``: every random choice goes through ``self.generator`` (a ``torch.Generator`` seeded
      with it); its state is saved with the model so a resumed run continues identically.

    Methods a subclass implements:

    * ``forward(q, qdot) -> (B, m)``; finite for every finite input, also far outside the region
      (clamp or extrapolate, never NaN);
    * ``learn(q, qdot, u) -> dict[str, float]``: one online step from a batch of pairs
      (``q, qdot: (B, n)``, ``u: (B, m)``); returns statistics such as ``{"loss": ...}``;
    * ``num_units() -> int``: centres / tiles / nodes / hidden units;
    * ``coverage(q) -> (B,)`` in [0, 1]: how much of the training data lies near ``q``.

    ``update`` wraps ``learn``: it snapshots the state, and if the step left any tensor
    non-finite it restores the snapshot and counts the rejection (``self.rejected``).
    All state lives in parameters and buffers (tensors only: no ``get_extra_state`` dicts, so that
    ``update``'s snapshot and ``torch.load(weights_only=True)`` work); a model whose buffers change
    size (growing networks) overrides ``_load_from_state_dict`` to resize them before loading. The
    generator's current state is written with every ``state_dict``.
    """

    def __init__(
        self,
        n: int,
        m: int,
        region_low: list[float] | tuple[float, ...],
        region_high: list[float] | tuple[float, ...],
        input: str = "affine",
        seed: int = 0,
        qdot_scale: float | list[float] = 1.0,
    ) -> None:
        super().__init__()
        if n < 1 or m < 1:
            raise ValueError(f"network: n={n} and m={m} must be >= 1")
        if input not in INPUT_KINDS:
            raise ValueError(f"network.input={input!r} is not known; allowed: {list(INPUT_KINDS)}")
        low = torch.as_tensor(region_low, dtype=torch.float64)
        high = torch.as_tensor(region_high, dtype=torch.float64)
        if low.shape != (n,) or high.shape != (n,):
            raise ValueError(f"train.region_low/high: need {n} values each, got {low.tolist()} / {high.tolist()}")
        if not bool((low < high).all()):
            raise ValueError(f"train.region_low={low.tolist()} must be below train.region_high={high.tolist()}")
        scale = torch.as_tensor(qdot_scale, dtype=torch.float64).expand(n).clone()
        if not bool((scale > 0).all()):
            raise ValueError(f"network.qdot_scale={scale.tolist()} must be > 0")
        self.n, self.m = int(n), int(m)
        self.input = input
        self.seed = int(seed)
        self.register_buffer("region_low", low)
        self.register_buffer("region_high", high)
        self.register_buffer("qdot_scale", scale)
        self.register_buffer("rejected", torch.zeros((), dtype=torch.long))
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        self.generator = torch.Generator(device="cpu").manual_seed(self.seed)
        self.register_buffer("generator_state", self.generator.get_state(), persistent=True)

    @abstractmethod
    def learn(self, q: Tensor, qdot: Tensor, u: Tensor) -> dict[str, float]:
        """One online step from pairs ``(q, qdot) -> u``; returns statistics."""

    @abstractmethod
    def coverage(self, q: Tensor) -> Tensor:
        """``(B,)`` in [0, 1]: how much training data lies near ``q``."""

    def update(self, q: Tensor, qdot: Tensor, u: Tensor) -> dict[str, float]:
        """``learn`` with a guard: a step that makes any tensor non-finite is undone and counted."""
        finite = torch.isfinite(q).all(-1) & torch.isfinite(qdot).all(-1) & torch.isfinite(u).all(-1)
        if not bool(finite.all()):
            q, qdot, u = q[finite], qdot[finite], u[finite]
        if q.shape[0] == 0:
            self.rejected += 1
            return {"rejected": 1.0}
        with torch.no_grad():
            snapshot = {k: v.detach().clone() for k, v in self.state_dict().items()}
        stats = self.learn(q, qdot, u)
        bad = any(t.is_floating_point() and not bool(torch.isfinite(t).all()) for t in self.state_dict().values())
        if bad:
            self.load_state_dict(snapshot)
            self.rejected += 1
            return {"rejected": 1.0}
        self.updates += 1
        return {**stats, "rejected": 0.0}

    def _save_to_state_dict(self, destination, prefix, keep_vars):  # noqa: ANN001
        self.generator_state = self.generator.get_state().to(self.generator_state.device)
        super()._save_to_state_dict(destination, prefix, keep_vars)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        key = prefix + "generator_state"
        if key in state_dict:
            self.generator.set_state(state_dict[key].detach().cpu().clone())

    def learn_in_region(
        self, x: Tensor, q: Tensor, qdot: Tensor, u: Tensor, step: Callable[[Tensor, Tensor, Tensor], dict]
    ) -> dict[str, float]:
        """``step(q, qdot, u)`` on the pairs whose normalised location ``x: (B, d)`` lies in [0, 1]^d.

        Clamping the others would credit their actions to the boundary units. ``loss`` covers the
        whole batch (before the step); ``outside`` is the fraction of pairs left out.
        """
        inside = ((x >= 0) & (x <= 1)).all(-1)
        if bool(inside.all()):
            return {**step(q, qdot, u), "outside": 0.0}
        with torch.no_grad():
            loss = float((self(q, qdot) - u).pow(2).mean())
        stats = step(q[inside], qdot[inside], u[inside]) if bool(inside.any()) else {}
        return {**stats, "loss": loss, "outside": 1.0 - float(inside.to(u.dtype).mean())}

    def normalise_q(self, q: Tensor) -> Tensor:
        """``q`` mapped to [0, 1]ⁿ over the operating region (not clamped): ``(B, n)``."""
        low = self.region_low.to(q.dtype)
        return (q - low) / (self.region_high.to(q.dtype) - low)

    def features_input(self, q: Tensor, qdot: Tensor) -> Tensor:
        """The generic input ``(q, q̇)`` normalised to about [0, 1]^{2n}: ``(B, 2n)``."""
        z = qdot / (2 * self.qdot_scale.to(q.dtype)) + 0.5
        return torch.cat((self.normalise_q(q), z), dim=-1)
