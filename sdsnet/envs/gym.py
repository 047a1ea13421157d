"""gymnasium environments over sdsnet's batched plants (extra ``rl``): a set-point tracking task.

``PlantEnv`` is one plant (``gymnasium.Env``); ``PlantVectorEnv`` is ``num_envs`` plants in one
batched plant (a native ``gymnasium.vector.VectorEnv``, not copies of ``PlantEnv``), per-element
parameters allowed. Both are built by ``gymnasium.make`` / ``gymnasium.make_vec`` after
``import sdsnet.envs`` (ids ``sdsnet/Bioreactor-v0``, ``sdsnet/TwoLinkArm-v0``, ``sdsnet/Linear-v0``).

The task (defaults from the plant's ``conf/task/<plant>.yaml``, the same numbers the Hydra runs use):

* an episode starts at a state drawn uniformly from the start box and tracks a set-point drawn from
  the set-point box, for ``episode_s`` seconds of ``control_dt`` steps; each step holds the action
  ``u`` for ``control_dt`` (``control_dt / dt`` substeps of ``integrator``, the plant's own ``advance``);
* observation ``[q, q*]`` (float32, ``2n`` values: the state, then the set-point);
* action ``u`` in the actuator box (``plant.u_low/u_high``; an unconstrained control gets the finite
  bounds ``±action_bound``), clipped into it before it is applied;
* reward ``−mean_i |100 (q_i − q*_i) / scale_i|``: minus the tracking error in % after the step
  (``scale = q*``, or 1 where ``q* = 0``, as in the rollout's metrics);
* ``terminated`` when the state leaves the plant's domain or turns non-finite (the rollout's
  divergence rule: the state is frozen at its last valid value), ``truncated`` at the episode length.

Perturbations: ``plant_params`` (absolute) / ``plant_scale`` (factors) of the true plant's
parameters — for the vector env each value may be one per environment — and ``measurement_noise``
(std of Gaussian noise on the observed state). ``reset(options=...)`` takes ``q0``, ``q_star`` and
``plant_params`` for that episode (per-episode randomisation).
"""

from __future__ import annotations

import math
from importlib import resources
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from hydra.utils import instantiate
from omegaconf import OmegaConf

from sdsnet.integrators import substeps
from sdsnet.plants.base import ControlAffinePlant

PLANT_OPTIONS = {"bioreactor": "bioreactor", "arm": "arm", "linear": "linear"}
ACTION_BOUND = 1e3  # the finite bound of an unconstrained control's Box


def _conf(group: str, name: str) -> Any:  # noqa: ANN401 - an OmegaConf node
    text = resources.files("sdsnet.conf").joinpath(group, f"{name}.yaml").read_text()
    return OmegaConf.create(text)


def _finite(values: torch.Tensor, bound: float) -> np.ndarray:
    return np.clip(values.detach().cpu().double().numpy(), -bound, bound)


class _Batch:
    """The batched simulation both envs share: ``B`` plants, their states, set-points and clocks."""

    def __init__(
        self,
        plant: str | ControlAffinePlant,
        num_envs: int,
        plant_params: dict[str, Any] | None,
        plant_scale: dict[str, Any] | None,
        dt: float | None,
        control_dt: float | None,
        integrator: str | None,
        episode_s: float | None,
        start_low: list[float] | None,
        start_high: list[float] | None,
        setpoint_low: list[float] | None,
        setpoint_high: list[float] | None,
        measurement_noise: float,
        action_bound: float,
        device: str,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} must be an integer >= 1")
        if isinstance(plant, str):
            if plant not in PLANT_OPTIONS:
                raise ValueError(f"plant={plant!r} is not known; allowed: {list(PLANT_OPTIONS)} or a plant object")
            task = _conf("task", plant)
            base = instantiate(_conf("plant", plant), device=device)
        elif isinstance(plant, ControlAffinePlant):
            task, base = None, plant.to(device=device)
        else:
            raise ValueError(f"plant={plant!r}: expected one of {list(PLANT_OPTIONS)} or a ControlAffinePlant")

        def pick(value: Any, key: str, section: str = "task") -> Any:  # noqa: ANN401
            if value is not None:
                return value
            if task is None:
                raise ValueError(f"{key}: needed for a plant object (no task defaults)")
            return OmegaConf.to_container(task[section])[key] if section == "task" else task.sim[key]

        self.dt = float(pick(dt, "dt", "sim"))
        self.control_dt = float(pick(control_dt, "control_dt", "sim"))
        self.integrator = str(pick(integrator, "integrator", "sim"))
        self.n_sub = substeps(self.dt, self.control_dt)
        self.episode_s = float(pick(episode_s, "episode_s"))
        if not (math.isfinite(self.episode_s) and self.episode_s >= self.control_dt):
            raise ValueError(f"episode_s={self.episode_s} must be >= control_dt={self.control_dt}")
        self.max_steps = round(self.episode_s / self.control_dt)
        boxes = {}
        for key, value in (
            ("start_low", start_low), ("start_high", start_high),
            ("setpoint_low", setpoint_low), ("setpoint_high", setpoint_high),
        ):  # fmt: skip
            box = torch.as_tensor(pick(value, key), dtype=base.dtype, device=base.device)
            if box.shape != (base.n,):
                raise ValueError(f"{key}: needs {base.n} values, got {box.tolist()}")
            boxes[key] = box
        for lo, hi in (("start_low", "start_high"), ("setpoint_low", "setpoint_high")):
            if bool((boxes[lo] > boxes[hi]).any()):
                raise ValueError(f"{lo}={boxes[lo].tolist()} must not exceed {hi}={boxes[hi].tolist()}")
        self.boxes = boxes
        if not (math.isfinite(measurement_noise) and measurement_noise >= 0):
            raise ValueError(f"measurement_noise={measurement_noise} must be a finite number >= 0")
        self.noise = float(measurement_noise)
        self.num_envs = num_envs
        self.nominal = base
        self.plant = self._perturbed(plant_params, plant_scale)
        self.action_bound = float(action_bound)
        n = base.n
        self.q = torch.zeros(num_envs, n, dtype=base.dtype, device=base.device)
        self.q_star = torch.zeros_like(self.q)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=base.device)
        self.generator = torch.Generator(device="cpu")

    def _perturbed(self, params: dict[str, Any] | None, scale: dict[str, Any] | None) -> ControlAffinePlant:
        """The true plant: the nominal one with ``params`` set and ``scale`` applied (per element if lists)."""
        values: dict[str, Any] = {}
        for name, value in (params or {}).items():
            if name not in self.nominal.params:
                raise ValueError(f"plant_params.{name}: no such parameter; allowed: {list(self.nominal.params)}")
            values[name] = torch.as_tensor(value, dtype=self.nominal.dtype)
        for name, factor in (scale or {}).items():
            if name not in self.nominal.params:
                raise ValueError(f"plant_scale.{name}: no such parameter; allowed: {list(self.nominal.params)}")
            nominal = self.nominal.params[name].cpu() if name not in values else values[name]
            f = torch.as_tensor(factor, dtype=self.nominal.dtype)
            values[name] = nominal * (f.view(-1, *([1] * nominal.dim())) if f.dim() == 1 else f)
        per_element = {k: v for k, v in values.items() if v.dim() > len(self.nominal.param_shape(k))}
        shared = {k: v for k, v in values.items() if k not in per_element}
        plant = self.nominal.with_params(**shared) if shared else self.nominal
        if per_element:
            lengths = {int(v.shape[0]) for v in per_element.values()}
            if lengths != {self.num_envs}:
                raise ValueError(f"per-environment parameters need {self.num_envs} values each, got {sorted(lengths)}")
            plant = plant.stacked([{k: v[i] for k, v in per_element.items()} for i in range(self.num_envs)])
        return plant

    def draw(self, rows: torch.Tensor, options: dict[str, Any] | None) -> None:
        """New episodes for the environments ``rows: (k,)`` long (start state, set-point, clock)."""
        options = options or {}
        k = int(rows.numel())
        b = self.boxes

        def uniform(lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
            r = torch.rand(k, lo.numel(), generator=self.generator, dtype=torch.float64).to(lo.device, lo.dtype)
            return lo + (hi - lo) * r

        q0 = options.get("q0")
        q_star = options.get("q_star")
        self.q[rows] = uniform(b["start_low"], b["start_high"]) if q0 is None else torch.as_tensor(
            q0, dtype=self.q.dtype, device=self.q.device
        ).expand(k, -1)
        self.q_star[rows] = uniform(b["setpoint_low"], b["setpoint_high"]) if q_star is None else torch.as_tensor(
            q_star, dtype=self.q.dtype, device=self.q.device
        ).expand(k, -1)
        self.steps[rows] = 0
        if options.get("plant_params"):
            self.plant = self._perturbed(options["plant_params"], None)

    def observe(self) -> np.ndarray:
        q = self.q
        if self.noise > 0:
            q = q + self.noise * torch.randn(q.shape, generator=self.generator, dtype=torch.float64).to(q)
        return torch.cat((q, self.q_star), dim=-1).detach().cpu().numpy().astype(np.float32)

    def advance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control interval for every environment: ``(reward, terminated, truncated)``, each ``(B,)``."""
        action = torch.as_tensor(np.asarray(u, dtype=np.float64), dtype=self.q.dtype, device=self.q.device)
        action = self.plant.clip(action.reshape(self.num_envs, self.nominal.m))
        with torch.no_grad():
            q_new = self.plant.advance(self.q, action, self.dt, self.n_sub, self.integrator)
        ok = self.plant.in_domain(q_new) & torch.isfinite(action).all(-1)
        self.q = torch.where(ok.unsqueeze(-1), q_new, self.q)
        self.steps += 1
        err = 100.0 * (self.q - self.q_star) / self.plant.error_scale(self.q_star)
        reward = -err.abs().mean(-1)
        reward = torch.where(ok, reward, torch.full_like(reward, -100.0 * self.nominal.n))
        truncated = (self.steps >= self.max_steps) & ok
        return reward.cpu().numpy(), (~ok).cpu().numpy(), truncated.cpu().numpy()

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        p = self.nominal
        wide = 1e6
        low = np.concatenate((_finite(p._domain_low, wide), _finite(self.boxes["setpoint_low"], wide)))
        high = np.concatenate((_finite(p._domain_high, wide), _finite(self.boxes["setpoint_high"], wide)))
        obs = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        act = spaces.Box(
            _finite(p.u_low, self.action_bound).astype(np.float32),
            _finite(p.u_high, self.action_bound).astype(np.float32),
            dtype=np.float32,
        )
        return obs, act


class PlantEnv(gym.Env):
    """One plant tracking a set-point (module docstring). Keyword arguments: ``plant`` (``"bioreactor"``,
    ``"arm"``, ``"linear"`` or a ``ControlAffinePlant``), ``plant_params``, ``plant_scale``, ``dt``,
    ``control_dt``, ``integrator``, ``episode_s``, ``start_low/high``, ``setpoint_low/high``,
    ``measurement_noise``, ``action_bound``, ``device``."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, plant: str | ControlAffinePlant = "bioreactor", **kwargs: Any) -> None:  # noqa: ANN401
        self._sim = _make(plant, 1, kwargs)
        self.observation_space, self.action_space = self._sim.spaces()

    @property
    def state(self) -> torch.Tensor:
        """The true state ``(n,)`` (float64, unrounded; the observation is float32)."""
        return self._sim.q[0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._sim.generator.manual_seed(int(seed))
        self._sim.draw(torch.zeros(1, dtype=torch.long, device=self._sim.q.device), options)
        return self._sim.observe()[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward, terminated, truncated = self._sim.advance(np.asarray(action).reshape(1, -1))
        return self._sim.observe()[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), {}


class PlantVectorEnv(VectorEnv):
    """``num_envs`` plants in one batched plant (module docstring); autoreset ``NEXT_STEP`` (gymnasium 1.x):
    the step after an episode ended resets that environment and returns its first observation with
    reward 0. Per-environment parameters: ``plant_params`` / ``plant_scale`` values of ``num_envs`` each."""

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, plant: str | ControlAffinePlant = "bioreactor", **kwargs: Any) -> None:  # noqa: ANN401
        self._sim = _make(plant, num_envs, kwargs)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = self._sim.spaces()
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._done = np.zeros(num_envs, dtype=bool)

    @property
    def state(self) -> torch.Tensor:
        """The true states ``(num_envs, n)`` (float64)."""
        return self._sim.q

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self._sim.generator.manual_seed(int(seed))
        self._sim.draw(torch.arange(self.num_envs, device=self._sim.q.device), options)
        self._done[:] = False
        return self._sim.observe(), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        done = self._done.copy()
        reward, terminated, truncated = self._sim.advance(actions)
        if done.any():  # these environments start a new episode instead (their action is ignored)
            rows = torch.as_tensor(np.flatnonzero(done), device=self._sim.q.device)
            self._sim.draw(rows, None)
            reward[done], terminated[done], truncated[done] = 0.0, False, False
        self._done = terminated | truncated
        return self._sim.observe(), reward, terminated, truncated, {}


def _make(plant: str | ControlAffinePlant, num_envs: int, kwargs: dict[str, Any]) -> _Batch:
    allowed = {
        "plant_params", "plant_scale", "dt", "control_dt", "integrator", "episode_s", "start_low", "start_high",
        "setpoint_low", "setpoint_high", "measurement_noise", "action_bound", "device",
    }  # fmt: skip
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"unknown keyword {unknown[0]!r}; allowed: {sorted(allowed)}")
    return _Batch(
        plant,
        num_envs,
        kwargs.get("plant_params"),
        kwargs.get("plant_scale"),
        kwargs.get("dt"),
        kwargs.get("control_dt"),
        kwargs.get("integrator"),
        kwargs.get("episode_s"),
        kwargs.get("start_low"),
        kwargs.get("start_high"),
        kwargs.get("setpoint_low"),
        kwargs.get("setpoint_high"),
        float(kwargs.get("measurement_noise", 0.0)),
        float(kwargs.get("action_bound", ACTION_BOUND)),
        str(kwargs.get("device", "cpu")),
    )
