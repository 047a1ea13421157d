"""TorchRL environments over sdsnet's batched plants (extra ``rl``, ``pip install -e ".[rl]"``; needs ``torchrl``).

``import sdsnet.envs.torchrl`` (``sdsnet.envs`` itself never imports torchrl). Two classes:

* ``PlantEnv(plant, batch_size=[B], device="cpu", dtype=torch.float32, **keywords)`` — a
  ``torchrl.envs.EnvBase`` over the same batched simulation as the gymnasium envs
  (``sdsnet.envs.batch.PlantBatch.step``: tensors stay on ``device``, no numpy). ``plant`` is
  ``"bioreactor"``, ``"arm"``, ``"linear"`` or a ``ControlAffinePlant``; the keywords are those of
  ``sdsnet.envs.gym.PlantEnv`` (``plant_params``/``plant_scale`` — lists of ``B`` values for
  per-element parameters —, ``dt``, ``control_dt``, ``integrator``, ``episode_s``, the start and
  set-point boxes, ``measurement_noise``, ``action_bound``, ``q0``, ``q_star``, ``setpoints``,
  ``phase_s``: see that module for the task). ``batch_size`` ``[]`` is one plant; ``[B1, B2, ...]``
  is ``B1·B2·...`` plants (per-element values then in that flat order).
* ``SpeedFieldTransform(model=..., gain=..., feedback=..., learn=..., v_bound=...)`` — a
  ``torchrl.envs.Transform`` that makes the action a desired velocity ``v`` and turns it into ``u``
  by SDS around an inverse model (``sdsnet.envs.speed_field``: the same ``SpeedFieldLayer``, the same
  keywords as the gymnasium ``SpeedFieldAction``). Append it directly on a ``PlantEnv``
  (``TransformedEnv(PlantEnv(...), SpeedFieldTransform())``, before any transform that changes
  ``"observation"``): it reads ``q`` from the observation the env emits.

Specs (``*B`` the batch size; ``dtype`` float32 by default, ``torch.float64`` for the simulation's
own numbers — the plants simulate in their own dtype, float64 for the named ones):

* ``"observation"``: ``Unbounded((*B, 2n))``, ``[q, q*]`` — the (measured) state, then the set-point it
  tracks now (the plant's domain bounds q; sensor noise may leave it);
* ``"action"``: ``Bounded((*B, m))`` in the actuator box (``±action_bound`` where a control is
  unconstrained), clipped into the actuator box before it is applied; with ``SpeedFieldTransform``,
  ``Bounded((*B, n))`` in ``[−v_bound, v_bound]`` (state units per second);
* ``"reward"``: ``(*B, 1)``, minus the tracking error in % after the step, ``−mean_i |100 (q_i − q*_i)/q*_i|``
  (``−100 n`` on termination); ``"terminated"`` (left the domain: the state is frozen),
  ``"truncated"`` (episode length), ``"done"``: ``(*B, 1)`` bool, as the gymnasium env.

Resets: ``reset()`` starts every element; a ``"_reset"`` entry ``(*B, 1)`` bool starts only those
(``rollout(..., break_when_any_done=False)`` does this), the others keep their state and clock.
``set_seed(s)`` seeds the start and set-point draws.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, Transform

from sdsnet.envs.gym import PlantFacts, as_space_dtype, make_batch
from sdsnet.envs.speed_field import SpeedFieldLayer, float_vector
from sdsnet.models.base import InverseModel
from sdsnet.plants.base import ControlAffinePlant


def _batch_size(batch_size: Sequence[int] | int | None) -> torch.Size:
    if batch_size is None:
        return torch.Size([])
    dims = [batch_size] if isinstance(batch_size, int) else list(batch_size)
    if any(isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in dims):
        raise ValueError(f"batch_size={batch_size!r} must be a list of integers >= 1 (or [] for one plant)")
    return torch.Size(dims)


class PlantEnv(PlantFacts, EnvBase):
    """``B`` plants tracking set-points as a TorchRL env (module docstring)."""

    def __init__(
        self,
        plant: str | ControlAffinePlant = "bioreactor",
        batch_size: Sequence[int] | int | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype | str = torch.float32,
        **kwargs: Any,  # noqa: ANN401 - the gymnasium env's keywords
    ) -> None:
        size = _batch_size(batch_size)
        out_dtype = as_space_dtype(dtype)
        if "device" in kwargs or "dtype" in kwargs:
            raise ValueError("device and dtype are arguments of the TorchRL PlantEnv itself, not keywords")
        super().__init__(device=device, batch_size=size)
        self._sim = make_batch(plant, math.prod(size), {**kwargs, "device": str(device), "dtype": out_dtype})
        self._num = self._sim.num_envs
        self._out_dtype = out_dtype
        self._make_specs()

    def _make_specs(self) -> None:
        sim, shape, dev, dt = self._sim, self.batch_size, self.device, self._out_dtype
        n, m = sim.nominal.n, sim.nominal.m
        _, _, act_low, act_high = sim.bounds()
        low = torch.as_tensor(act_low, dtype=dt, device=dev).expand(*shape, m)
        high = torch.as_tensor(act_high, dtype=dt, device=dev).expand(*shape, m)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*shape, 2 * n), dtype=dt, device=dev), shape=shape, device=dev
        )
        self.action_spec = Bounded(low=low, high=high, shape=(*shape, m), dtype=dt, device=dev)
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=dt, device=dev)
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=shape, device=dev)

    # what a transform reads (nominal_plant, plant_name, control_dt): from PlantFacts, as the gymnasium envs

    @property
    def state(self) -> Tensor:
        """The true states ``(*B, n)`` in the plant's dtype (the observation may carry sensor noise)."""
        return self._sim.q.reshape(*self.batch_size, -1)

    # ------------------------------------------------------------------ EnvBase
    def _observation(self) -> Tensor:
        return self._sim.observe_tensor().to(self._out_dtype).reshape(*self.batch_size, -1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:  # noqa: ANN401
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            rows = torch.arange(self._num, device=self._sim.q.device)
        else:
            rows = reset.reshape(self._num, -1).any(-1).to(self._sim.q.device).nonzero().squeeze(-1)
        self._sim.draw(rows, None)
        no = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return TensorDict(
            {"observation": self._observation(), "done": no, "terminated": no.clone(), "truncated": no.clone()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward, terminated, truncated = self._sim.step(tensordict.get("action").reshape(self._num, -1))
        shape = (*self.batch_size, 1)
        terminated, truncated = terminated.reshape(shape), truncated.reshape(shape)
        return TensorDict(
            {
                "observation": self._observation(),
                "reward": reward.to(self._out_dtype).reshape(shape),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._sim.generator.manual_seed(int(seed))


class SpeedFieldTransform(Transform):
    """The desired velocity ``v: (*B, n)`` as the action of a ``PlantEnv``, turned into ``u`` by SDS around
    an inverse model (module docstring; keywords as ``sdsnet.envs.SpeedFieldAction``). ``layer`` is the
    ``SpeedFieldLayer`` (its ``model``, ``controller``, ``w``), built when the transform meets its env."""

    def __init__(
        self,
        *,
        model: InverseModel | str | None = None,
        checkpoint: str | Path | None = None,
        gain: float | Sequence[float] | None = None,
        feedback: bool = True,
        learn: bool = False,
        v_bound: float | Sequence[float] = 1.0,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=["action"], out_keys_inv=["action"])
        for key, flag in (("feedback", feedback), ("learn", learn)):
            if not isinstance(flag, bool):
                raise ValueError(f"{key}={flag!r} must be True or False")
        float_vector(v_bound, "v_bound", None, 0.0, True)  # what can be checked before the env is known
        if gain is not None:
            float_vector(gain, "gain", None, 0.0, False)
        self._kwargs = {
            "model": model, "checkpoint": checkpoint, "gain": gain, "feedback": feedback, "learn": learn,
            "v_bound": v_bound,
        }  # fmt: skip
        self.layer: SpeedFieldLayer | None = None
        self._q: Tensor | None = None

    def _env(self) -> PlantEnv:
        parent = self.parent
        base = getattr(parent, "base_env", parent)
        if not isinstance(base, PlantEnv):
            raise ValueError(f"SpeedFieldTransform: needs an sdsnet.envs.torchrl.PlantEnv, got {type(base).__name__}")
        return base

    def _ensure_layer(self) -> SpeedFieldLayer:
        if self.layer is None:
            env = self._env()
            self.layer = SpeedFieldLayer(
                env.nominal_plant, env.control_dt, env.plant_name, device=env.device, num_envs=env._num,
                **self._kwargs,
            )  # fmt: skip
        return self.layer

    def _states(self, observation: Tensor) -> Tensor:
        n = self._ensure_layer().nominal.n
        return observation[..., :n].reshape(-1, n)

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        layer = self._ensure_layer()
        spec = input_spec["full_action_spec", "action"]
        shape = (*spec.shape[:-1], layer.nominal.n)
        bound = layer.v_bound.to(device=spec.device, dtype=spec.dtype).expand(shape)
        input_spec["full_action_spec", "action"] = Bounded(
            low=-bound, high=bound, shape=shape, dtype=spec.dtype, device=spec.device
        )
        return input_spec

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        layer = self._ensure_layer()
        q = self._states(tensordict_reset.get("observation"))
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None or layer.w is None:
            layer.reset(q)
        else:
            layer.reset_rows(reset.reshape(q.shape[0], -1).any(-1))
        self._q = q
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        layer = self._ensure_layer()
        if self._q is None:
            raise RuntimeError("SpeedFieldTransform: step before reset")
        v = tensordict.get("action")
        u = layer.act(self._q, v.reshape(self._q.shape))
        return tensordict.set("action", u.to(v.dtype).reshape(*v.shape[:-1], -1))

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        layer = self._ensure_layer()
        q_next = self._states(next_tensordict.get("observation"))
        layer.observe(q_next, ~next_tensordict.get("terminated").reshape(-1))
        self._q = q_next
        return next_tensordict
