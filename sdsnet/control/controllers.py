"""The static inverse-dynamics controller and the SDS controller (SPEC §0.2, §2.2)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import Tensor

from sdsnet.control.speed_field import SpeedField
from sdsnet.models.base import InverseModel

VELOCITY_SOURCES = ("backward", "exact")


class Controller(ABC):
    """A sampled state-feedback controller, acting once per control interval ``control_dt``.

    Contract: ``reset(q0)`` starts B episodes from ``q0: (B, n)``; ``act(q, q_star, qdot=None,
    active=None)`` returns the control ``u: (B, m)`` to hold over the next interval. ``qdot`` is
    the plant's measured instantaneous velocity (only used when ``needs_velocity``); ``active: (B,)``
    bool marks elements still running (a frozen element's state must not change). ``state_dict``
    / ``load_state_dict`` hold the controller's state as tensors.

    ``act`` must not read tensors back to the host (no ``bool(tensor)``, ``.item()``, boolean-mask
    indexing), so that a rollout can compile the control interval into one kernel
    (``sim.compile``); a controller that cannot keep to that (one that learns or draws random
    numbers inside ``act``) sets ``compilable = False`` and runs eagerly.
    """

    needs_velocity: bool = False
    compilable: bool = True

    @abstractmethod
    def reset(self, q0: Tensor) -> None:
        """Start new episodes from ``q0: (B, n)``."""

    @abstractmethod
    def act(self, q: Tensor, q_star: Tensor, qdot: Tensor | None = None, active: Tensor | None = None) -> Tensor:
        """The control for the next interval: ``(B, m)``."""

    def state_dict(self) -> dict[str, Tensor]:
        """The controller's state, tensors only."""
        return {}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Restore what ``state_dict`` returned."""


class SDSController(Controller):
    """Static and Dynamic State feedback (SDS), discrete form of SPEC §2.2::

        u_ff = p(q, v(q))
        w   ← w + Δt_c Λ (u_ff − p(q, q̂̇))         (from the second control instant on)
        u   = saturate(u_ff + w)

    ``gain`` (Λ ≥ 0) is a scalar or one value per batch element; Λ = 0 is the static controller
    ``u = p(q, v(q))``. The velocity ``q̂̇`` is the backward difference over the last control
    interval (``velocity="backward"``, default) or the plant's exact instantaneous velocity
    (``velocity="exact"``). With ``clip=True`` the output is clamped into ``[u_low, u_high]``;
    ``anti_windup=True`` adds conditional integration (a component of w stops integrating while
    its output is saturated and the update would push it further out). Stability of the discrete
    loop needs ``Λ·Δt_c`` below about 1 (SPEC §2.2).

    ``act`` is a template: a subclass changes the compensation term, the increment of w over one
    control interval, by overriding ``compensation`` (and ``integrating``, whether w integrates at
    all), and keeps the rest of the update (velocity estimate, anti-windup, frozen elements, output).
    """

    def __init__(
        self,
        model: InverseModel,
        speed_field: SpeedField,
        gain: float | Sequence[float] | Tensor = 1.0,
        control_dt: float = 0.5,
        velocity: str = "backward",
        clip: bool = False,
        anti_windup: bool = False,
        u_low: Tensor | Sequence[float] | None = None,
        u_high: Tensor | Sequence[float] | None = None,
    ) -> None:
        gain_t = torch.as_tensor(gain, dtype=torch.float64)
        if gain_t.dim() > 1 or not bool(torch.isfinite(gain_t).all()) or bool((gain_t < 0).any()):
            raise ValueError(f"controller.gain={gain_t.tolist()} must be finite and >= 0 (a scalar or one per episode)")
        if not control_dt > 0:
            raise ValueError(f"sim.control_dt={control_dt} must be > 0")
        if velocity not in VELOCITY_SOURCES:
            raise ValueError(f"controller.velocity={velocity!r} is not known; allowed: {list(VELOCITY_SOURCES)}")
        if anti_windup and not clip:
            raise ValueError("controller.anti_windup=true needs controller.clip=true (it acts on saturation)")
        self.model = model
        self.speed_field = speed_field
        self.gain = gain_t
        self._integrating = bool((gain_t > 0).any())  # read once here, never in the loop (no host sync)
        self.control_dt = float(control_dt)
        self.velocity = velocity
        self.clip = bool(clip)
        self.anti_windup = bool(anti_windup)
        self.u_low = None if u_low is None else torch.as_tensor(u_low, dtype=torch.float64)
        self.u_high = None if u_high is None else torch.as_tensor(u_high, dtype=torch.float64)
        finite = [t for t in (self.u_low, self.u_high) if t is not None and bool(torch.isfinite(t).any())]
        if self.clip and not finite:
            raise ValueError("controller.clip=true needs an actuator box: set plant.u_low and/or plant.u_high")
        self.needs_velocity = velocity == "exact"
        self.w: Tensor | None = None
        self.q_prev: Tensor | None = None

    def reset(self, q0: Tensor) -> None:
        batch = q0.shape[0]
        if self.gain.dim() == 1 and self.gain.shape[0] != batch:
            raise ValueError(f"controller.gain: has {self.gain.shape[0]} values for a batch of {batch} episodes")
        self.gain = self.gain.to(q0.device, q0.dtype)
        if self.u_low is not None:
            self.u_low = self.u_low.to(q0.device, q0.dtype)
        if self.u_high is not None:
            self.u_high = self.u_high.to(q0.device, q0.dtype)
        self.w = torch.zeros(batch, self.model.m, dtype=q0.dtype, device=q0.device)
        self.q_prev = None

    def _saturate(self, u: Tensor) -> Tensor:
        if not self.clip:
            return u
        if self.u_low is not None:
            u = torch.maximum(u, self.u_low)
        if self.u_high is not None:
            u = torch.minimum(u, self.u_high)
        return u

    @property
    def integrating(self) -> bool:
        """Whether w integrates at all: some Λ > 0 (with Λ = 0 everywhere SDS is the static controller).

        Decided when Λ is set (constructor, ``load_state_dict``), so ``act`` never reads a tensor back."""
        return self._integrating

    def compensation(self, q: Tensor, u_ff: Tensor, qdot_hat: Tensor) -> Tensor:
        """The increment of w over one control interval, ``Δt_c Λ (u_ff − p(q, q̂̇))``: ``(B, m)``.

        ``q, qdot_hat: (B, n)`` the measured state and velocity estimate, ``u_ff: (B, m)`` the static term.
        """
        gain = self.gain.reshape(-1, 1) if self.gain.dim() == 1 else self.gain
        return self.control_dt * gain * (u_ff - self.model(q, qdot_hat))

    def act(self, q: Tensor, q_star: Tensor, qdot: Tensor | None = None, active: Tensor | None = None) -> Tensor:
        if self.w is None:
            raise RuntimeError(f"{type(self).__name__}.act called before reset(q0)")
        v_des = self.speed_field(q, q_star)
        u_ff = self.model(q, v_des)
        if self.q_prev is not None and self.integrating:
            qdot_hat = (q - self.q_prev) / self.control_dt if self.velocity == "backward" else qdot
            if qdot_hat is None:
                raise ValueError("controller.velocity='exact' needs the measured velocity from the rollout")
            dw = self.compensation(q, u_ff, qdot_hat)
            if self.anti_windup:
                raw = u_ff + self.w
                high = self.u_high if self.u_high is not None else torch.full_like(raw[0], torch.inf)
                low = self.u_low if self.u_low is not None else torch.full_like(raw[0], -torch.inf)
                windup = ((raw >= high) & (dw > 0)) | ((raw <= low) & (dw < 0))
                dw = torch.where(windup, torch.zeros_like(dw), dw)
            w_new = self.w + dw
            self.w = w_new if active is None else torch.where(active.unsqueeze(-1), w_new, self.w)
        u = self._saturate(u_ff + self.w)
        self.q_prev = q
        return u

    def state_dict(self) -> dict[str, Tensor]:
        state = {"gain": self.gain.clone()}
        if self.w is not None:
            state["w"] = self.w.clone()
        if self.q_prev is not None:
            state["q_prev"] = self.q_prev.clone()
        return state

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.gain = state["gain"].clone()
        self._integrating = bool((self.gain > 0).any())
        self.w = state["w"].clone() if "w" in state else None
        self.q_prev = state["q_prev"].clone() if "q_prev" in state else None


class StaticController(SDSController):
    """The static inverse-dynamics controller ``u = saturate(p(q, v(q)))``: SDS with Λ = 0."""

    def __init__(
        self,
        model: InverseModel,
        speed_field: SpeedField,
        control_dt: float = 0.5,
        clip: bool = False,
        u_low: Tensor | Sequence[float] | None = None,
        u_high: Tensor | Sequence[float] | None = None,
        gain: float | Sequence[float] | Tensor = 0.0,
    ) -> None:
        gain_t = torch.as_tensor(gain, dtype=torch.float64)
        if bool((gain_t != 0).any()):
            raise ValueError(f"controller.gain={gain_t.tolist()}: the static controller has no feedback gain (0 only)")
        super().__init__(model, speed_field, gain=gain_t, control_dt=control_dt, clip=clip, u_low=u_low, u_high=u_high)
