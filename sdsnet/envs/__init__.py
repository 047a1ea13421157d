"""gymnasium environments over sdsnet's plants (extra ``rl``: ``pip install -e ".[rl]"``).

``import sdsnet.envs`` registers ``sdsnet/Bioreactor-v0``, ``sdsnet/TwoLinkArm-v0`` and
``sdsnet/Linear-v0``: ``gymnasium.make(id, **kwargs)`` gives a ``PlantEnv`` and
``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` a ``PlantVectorEnv``
(one batched plant). See ``sdsnet.envs.gym`` for the task, the spaces and the keyword arguments.
``SpeedFieldAction`` / ``SpeedFieldActionVector`` (``sdsnet.envs.speed_field``) make the action a desired
velocity that SDS turns into the control. The TorchRL env and transform are in ``sdsnet.envs.torchrl``
(``import sdsnet.envs.torchrl``; it needs ``torchrl``, which this package does not import).
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError('sdsnet.envs needs gymnasium: pip install -e ".[rl]"') from exc

from sdsnet.envs.gym import PlantEnv, PlantVectorEnv
from sdsnet.envs.speed_field import SpeedFieldAction, SpeedFieldActionVector, SpeedFieldLayer

ENV_IDS = {"sdsnet/Bioreactor-v0": "bioreactor", "sdsnet/TwoLinkArm-v0": "arm", "sdsnet/Linear-v0": "linear"}

for _id, _plant in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="sdsnet.envs.gym:PlantEnv",
            vector_entry_point="sdsnet.envs.gym:PlantVectorEnv",
            kwargs={"plant": _plant},
        )

__all__ = ["ENV_IDS", "PlantEnv", "PlantVectorEnv", "SpeedFieldAction", "SpeedFieldActionVector", "SpeedFieldLayer"]
