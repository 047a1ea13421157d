"""gymnasium environments over the batched plants (extra ``rl``): the checker, the vector env against
the batched rollout (same actions, same trajectory to 1e-12 in float64), autoreset, per-element
parameters, set-point schedules, the observation dtype, the divergence rule and bad keywords."""

from __future__ import annotations

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

import sdsnet.envs  # noqa: E402  (registers the ids)
from sdsnet.control import ProportionalField, SDSController  # noqa: E402
from sdsnet.models import AnalyticInverse  # noqa: E402
from sdsnet.plants import Bioreactor  # noqa: E402
from sdsnet.sim import Protocol, rollout  # noqa: E402

F64 = torch.float64
Q0 = [0.0737, 0.8760]
SETPOINTS = [[0.1287, 0.8688], [0.1737, 0.7978]]
FIG3 = {"q0": Q0, "setpoints": SETPOINTS, "episode_s": 100.0, "dtype": "float64"}  # Fig. 3's protocol


@pytest.mark.parametrize("env_id", list(sdsnet.envs.ENV_IDS))
def test_every_registered_env_passes_the_checker(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    n = env.unwrapped.state.shape[0]
    assert obs.shape == (2 * n,) and obs.dtype == np.float32
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, again)  # seeded resets draw the same start and set-point


def test_vector_env_reproduces_the_batched_rollout():
    """Fig. 3's SDS loop (analytic model with γ̃ = γ/1.13) as a batched rollout of 3 plants with γ × 1,
    1.1, 1.2; its recorded controls fed to a 3-env ``make_vec`` env with the same per-element γ give
    the same states at every control instant (float64, to 1e-12)."""
    scale = [1.0, 1.1, 1.2]
    plant = Bioreactor().stacked([{"gamma": 0.48 * s} for s in scale])
    model = AnalyticInverse(Bioreactor().with_params(gamma=0.48 / 1.13))
    controller = SDSController(model, ProportionalField(field_gain=0.3), gain=1.0, control_dt=0.5)
    q0 = torch.tensor([[0.0737, 0.876]], dtype=F64).expand(3, -1)
    setpoints = torch.tensor([[0.1287, 0.8688], [0.1737, 0.7978]], dtype=F64).unsqueeze(1).expand(-1, 3, -1)
    result = rollout(plant, controller, Protocol(q0=q0, setpoints=setpoints, phase_s=50.0), record=True)
    assert not bool(result.diverged.any())

    env = gym.make_vec(
        "sdsnet/Bioreactor-v0", num_envs=3, vectorization_mode="vector_entry_point",
        plant_scale={"gamma": scale}, episode_s=100.0,
    )  # fmt: skip
    env.reset(seed=0, options={"q0": q0.numpy(), "q_star": setpoints[0].numpy()})
    for k in range(result.u.shape[0]):
        _, reward, terminated, truncated, _ = env.step(result.u[k].numpy())
        torch.testing.assert_close(env.unwrapped.state, result.q[k + 1], rtol=0, atol=1e-12)
        assert not terminated.any()
    assert truncated.all()  # 200 steps of 0.5 s: the 100 s episode ends
    assert reward.shape == (3,) and np.all(reward <= 0)


def test_autoreset_next_step_and_per_element_parameters():
    env = gym.make_vec(
        "sdsnet/Bioreactor-v0", num_envs=2, vectorization_mode="vector_entry_point",
        plant_scale={"gamma": [1.0, 1.13]}, episode_s=1.0,
    )  # fmt: skip
    obs, _ = env.reset(seed=1, options={"q0": [0.15, 0.85], "q_star": [0.15, 0.85]})
    u = np.tile([0.8, 0.0], (2, 1))
    _, _, _, truncated, _ = env.step(u)
    assert not truncated.any()
    state_1 = env.unwrapped.state.clone()
    assert not torch.allclose(state_1[0], state_1[1])  # the same action on two different plants
    _, _, _, truncated, _ = env.step(u)
    assert truncated.all()  # 2 steps of 0.5 s
    obs, reward, terminated, truncated, _ = env.step(u)  # NEXT_STEP autoreset: a new episode, reward 0
    np.testing.assert_array_equal(reward, [0.0, 0.0])
    assert not terminated.any() and not truncated.any()
    assert obs.shape == (2, 4)


def test_leaving_the_domain_terminates_and_freezes_the_state():
    env = gym.make("sdsnet/Bioreactor-v0")
    env.reset(seed=0, options={"q0": [0.15, 0.85], "q_star": [0.15, 0.85]})
    before = env.unwrapped.state.clone()
    _, reward, terminated, truncated, _ = env.step(np.array([-1000.0, -1000.0], dtype=np.float32))
    assert terminated and not truncated and reward < -100.0
    torch.testing.assert_close(env.unwrapped.state, before, rtol=0, atol=0)


def test_bad_keywords_name_the_key():
    with pytest.raises(ValueError, match="unknown keyword 'gamma'"):
        gym.make("sdsnet/Bioreactor-v0", gamma=0.5)
    with pytest.raises(ValueError, match="plant_params.mass: no such parameter"):
        gym.make("sdsnet/Bioreactor-v0", plant_params={"mass": 1.0})
    with pytest.raises(ValueError, match="needs 2 values"):
        gym.make("sdsnet/Bioreactor-v0", start_low=[0.1])
    with pytest.raises(ValueError, match="per-environment parameters need 3 values"):
        gym.make_vec("sdsnet/Bioreactor-v0", num_envs=3, vectorization_mode="vector_entry_point",
                     plant_scale={"gamma": [1.0, 1.1]})  # fmt: skip


def test_setpoint_schedule_of_the_env():
    """The env's own schedule: set-point 2 from step 100 on, observed after the step that ends phase 1."""
    env = gym.make("sdsnet/Bioreactor-v0", **FIG3)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, np.array([*Q0, *SETPOINTS[0]]))
    u = env.unwrapped.nominal_plant.inverse(torch.tensor([Q0], dtype=F64), torch.zeros(1, 2, dtype=F64))[0]
    for k in range(101):
        obs, _, _, truncated, _ = env.step(u.numpy())
        np.testing.assert_array_equal(obs[2:], SETPOINTS[0] if k < 99 else SETPOINTS[1])
    obs, _ = env.reset(options={"q_star": [0.15, 0.85]})  # a reset option replaces the keyword schedule
    np.testing.assert_array_equal(obs[2:], [0.15, 0.85])
    env = gym.make("sdsnet/Bioreactor-v0", episode_s=10.0)
    obs, _ = env.reset(options={"setpoints": SETPOINTS, "phase_s": 1.0})
    for _ in range(2):
        obs, *_ = env.step(u.numpy())
    np.testing.assert_array_equal(obs[2:], np.float32(SETPOINTS[1]))


def test_bad_episode_options_name_the_key():
    with pytest.raises(ValueError, match="'q_star' and 'setpoints' exclude each other"):
        gym.make("sdsnet/Bioreactor-v0", q_star=[0.15, 0.85], setpoints=SETPOINTS)
    with pytest.raises(ValueError, match="phase_s=0.3 must be a positive multiple of control_dt=0.5"):
        gym.make("sdsnet/Bioreactor-v0", setpoints=SETPOINTS, phase_s=0.3)
    with pytest.raises(ValueError, match="phase_s: only with a set-point schedule"):
        gym.make("sdsnet/Bioreactor-v0", phase_s=10.0)
    with pytest.raises(ValueError, match=r"dtype='float16' is not allowed; allowed: \['float32', 'float64'\]"):
        gym.make("sdsnet/Bioreactor-v0", dtype="float16")
    with pytest.raises(ValueError, match=r"q0: expected shape \(2,\) or \(1, 2\), got \(3,\)"):
        gym.make("sdsnet/Bioreactor-v0", q0=[0.1, 0.8, 0.0])
    env = gym.make("sdsnet/Bioreactor-v0")
    with pytest.raises(ValueError, match="reset option 'q_0' is not known"):
        env.reset(options={"q_0": Q0})
    with pytest.raises(ValueError, match="reset option q0=.* is outside the plant's domain"):
        env.reset(options={"q0": [2.0, 0.5]})
