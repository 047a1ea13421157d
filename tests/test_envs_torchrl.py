"""The TorchRL env and transform (``sdsnet.envs.torchrl``, needs torchrl): the spec checker for every plant,
plain and with ``SpeedFieldTransform``; rollouts with a random policy and a ``TensorDictModule``; the
recorded controls of a batched ``sdsnet.sim.rollout`` replayed through the env give its states (float64,
to 1e-12, per-element γ); the transform with the proportional field is Fig. 3's SDS rollout; partial
resets of the env and of the transform's w; online learning through the transform; bad keywords."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("gymnasium")
pytest.importorskip("torchrl")

from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from sdsnet.control import ProportionalField, SDSController  # noqa: E402
from sdsnet.envs.torchrl import PlantEnv, SpeedFieldTransform  # noqa: E402
from sdsnet.models import AnalyticInverse  # noqa: E402
from sdsnet.models.rbf import RBFInverse  # noqa: E402
from sdsnet.plants import Bioreactor  # noqa: E402
from sdsnet.sim import Protocol, rollout  # noqa: E402

F64 = torch.float64
Q0 = [0.0737, 0.8760]
SETPOINTS = [[0.1287, 0.8688], [0.1737, 0.7978]]
PLANTS = ("bioreactor", "arm", "linear")


def approximate() -> AnalyticInverse:
    return AnalyticInverse(Bioreactor().with_params(gamma=0.48 / 1.13))


class Proportional(torch.nn.Module):
    """v = 0.3 (q* − q) from the observation [q, q*] (the paper's speed field, as a policy module)."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        n = observation.shape[-1] // 2
        return 0.3 * (observation[..., n:] - observation[..., :n])


def fig3_rollout(plant, batch: int, phase_s: float = 50.0):
    controller = SDSController(approximate(), ProportionalField(0.3), gain=1.0, control_dt=0.5)
    protocol = Protocol(
        q0=torch.tensor([Q0], dtype=F64).expand(batch, -1),
        setpoints=torch.tensor(SETPOINTS, dtype=F64).unsqueeze(1).expand(-1, batch, -1),
        phase_s=phase_s,
    )
    return rollout(plant, controller, protocol, record=True)


@pytest.mark.parametrize("plant", PLANTS)
def test_specs_pass_the_checker_for_every_plant(plant):
    for batch_size in ([], [3]):
        check_env_specs(PlantEnv(plant, batch_size=batch_size), seed=0)
        check_env_specs(TransformedEnv(PlantEnv(plant, batch_size=batch_size), SpeedFieldTransform()), seed=0)
    env = PlantEnv(plant, batch_size=[2], dtype=torch.float64)
    n, m = env.nominal_plant.n, env.nominal_plant.m
    assert env.observation_spec["observation"].shape == (2, 2 * n) and env.action_spec.shape == (2, m)
    assert env.observation_spec["observation"].dtype == torch.float64


def test_rollouts_with_a_random_policy_and_a_module():
    env = PlantEnv("linear", batch_size=[4], episode_s=2.0)
    env.set_seed(0)
    data = env.rollout(5)
    assert data.batch_size == (4, 5) and data["next", "reward"].dtype == torch.float32
    torch.manual_seed(0)
    linear = torch.nn.Linear(4, 2, dtype=torch.float32)  # the env's default dtype (the suite's default is float64)
    policy = TensorDictModule(linear, in_keys=["observation"], out_keys=["action"])
    data = env.rollout(30, policy, break_when_any_done=False)
    assert data.batch_size == (4, 30) and bool(data["next", "truncated"][:, 19].all())  # 2 s of 0.1 s steps
    assert not bool(data["next", "done"][:, 20].any())  # partial reset of the done rows: a new episode
    bio = TransformedEnv(PlantEnv("bioreactor", batch_size=[2], q0=Q0, q_star=SETPOINTS[0]), SpeedFieldTransform())
    data = bio.rollout(20, TensorDictModule(Proportional(), in_keys=["observation"], out_keys=["action"]))
    assert data.batch_size == (2, 20) and not bool(data["next", "done"].any())
    assert data["action"].shape == (2, 20, 2)  # v, the desired velocity


def test_replayed_controls_give_the_batched_rollouts_states():
    """Fig. 3's SDS loop as a batched rollout of 3 plants with γ × 1, 1.1, 1.2; its recorded controls fed to a
    batch-3 TorchRL env with the same per-element γ give the same states at every control instant."""
    scale = [1.0, 1.1, 1.2]
    result = fig3_rollout(Bioreactor().stacked([{"gamma": 0.48 * s} for s in scale]), batch=3, phase_s=10.0)
    env = PlantEnv(
        "bioreactor", batch_size=[3], dtype=torch.float64, plant_scale={"gamma": scale}, q0=Q0, setpoints=SETPOINTS,
        episode_s=20.0,
    )  # fmt: skip
    steps = iter(result.u)

    def replay(td):
        return td.set("action", next(steps))

    data = env.rollout(40, replay)
    torch.testing.assert_close(data["next", "observation"][..., :2].transpose(0, 1), result.q[1:], rtol=0, atol=1e-12)
    torch.testing.assert_close(data["observation"][:, 0, :2], result.q[0], rtol=0, atol=0)
    assert bool(data["next", "truncated"][:, -1].all()) and not bool(data["next", "terminated"].any())


def test_transform_with_the_proportional_field_is_fig3s_sds_rollout():
    """Fig. 3's approximate-feedback loop, 10 s phases: the transform gives the rollout's states and end errors."""
    result = fig3_rollout(Bioreactor(), batch=1, phase_s=10.0)
    base = PlantEnv("bioreactor", batch_size=[1], dtype=torch.float64, q0=Q0, setpoints=SETPOINTS, episode_s=20.0)
    env = TransformedEnv(base, SpeedFieldTransform(model=approximate()))
    data = env.rollout(40, TensorDictModule(Proportional(), in_keys=["observation"], out_keys=["action"]))
    q = data["next", "observation"][0, :, :2]
    torch.testing.assert_close(q, result.q[1:, 0], rtol=0, atol=1e-12)
    target = torch.tensor(SETPOINTS, dtype=F64)
    ends = 100.0 * (q[[19, 39]] - target) / target
    torch.testing.assert_close(ends, result.phase_end_error_pct[:, 0], rtol=0, atol=1e-9)


def test_partial_reset_starts_only_the_marked_elements():
    transform = SpeedFieldTransform()
    env = TransformedEnv(PlantEnv("bioreactor", batch_size=[3], dtype=torch.float64), transform)
    env.set_seed(1)
    td = env.reset()
    for _ in range(3):
        td["action"] = torch.full((3, 2), 0.001, dtype=F64)
        td = env.step(td)["next"]
    w = transform.layer.w.clone()
    state = env.base_env.state.clone()
    assert bool((w != 0).all())
    mask = torch.tensor([[True], [False], [True]])
    td = env.reset(td.set("_reset", mask))
    assert not bool(td["done"].any())
    torch.testing.assert_close(env.base_env.state[1], state[1], rtol=0, atol=0)  # row 1 goes on
    assert not torch.equal(env.base_env.state[0], state[0]) and not torch.equal(env.base_env.state[2], state[2])
    torch.testing.assert_close(transform.layer.w[1], w[1], rtol=0, atol=0)
    assert not bool(transform.layer.w[[0, 2]].any())  # the reset rows start with w = 0
    assert env.base_env._sim.steps.tolist() == [0, 3, 0]


def test_learn_true_through_the_transform():
    network = RBFInverse(2, 2, [0.05, 0.55], [0.35, 0.95], qdot_scale=0.05, units=16)
    gen = torch.Generator().manual_seed(0)
    q = torch.tensor([0.05, 0.55], dtype=F64) + 0.3 * torch.rand(64, 2, generator=gen, dtype=F64)
    qdot = 0.05 * torch.randn(64, 2, generator=gen, dtype=F64)
    network.update(q, qdot, Bioreactor().inverse(q, qdot))
    before = network.weight.clone()
    base = PlantEnv("bioreactor", batch_size=[2], q0=Q0, q_star=SETPOINTS[0])
    env = TransformedEnv(base, SpeedFieldTransform(model=network, learn=True))
    env.rollout(3, TensorDictModule(Proportional(), in_keys=["observation"], out_keys=["action"]))
    assert not torch.equal(network.weight, before) and int(network.updates) == 1 + 3


def test_bad_keywords_are_named():
    with pytest.raises(ValueError, match="unknown keyword 'gamma'"):
        PlantEnv("bioreactor", gamma=0.5)
    with pytest.raises(ValueError, match=r"batch_size=\[0\] must be a list of integers >= 1"):
        PlantEnv("bioreactor", batch_size=[0])
    with pytest.raises(ValueError, match="dtype=torch.float16 is not allowed"):
        PlantEnv("bioreactor", dtype=torch.float16)
    with pytest.raises(ValueError, match="per-environment parameters need 3 values"):
        PlantEnv("bioreactor", batch_size=[3], plant_scale={"gamma": [1.0, 1.1]})
    with pytest.raises(ValueError, match="feedback=1 must be True or False"):
        SpeedFieldTransform(feedback=1)
    with pytest.raises(ValueError, match="v_bound=-1.0 must be"):
        SpeedFieldTransform(v_bound=-1.0)
    with pytest.raises(ValueError, match="model='exact' is not known"):
        _ = TransformedEnv(PlantEnv("bioreactor"), SpeedFieldTransform(model="exact")).action_spec
