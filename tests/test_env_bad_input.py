"""Bad inputs to the gymnasium envs fail before any work with a one-line ``ValueError`` naming what is wrong
and what is allowed: a step's action (shape, type; non-finite values keep the divergence rule) and
per-environment ``plant_params`` / ``plant_scale`` values of the wrong length."""

from __future__ import annotations

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

import sdsnet.envs  # noqa: E402, F401  (registers the ids)

BIO = "sdsnet/Bioreactor-v0"
NEED4 = "per-environment parameters need 4 values each (num_envs)"


def _single():
    env = gym.make(BIO)
    env.reset(seed=0)
    return env


def _vector(**kwargs):
    env = gym.make_vec(BIO, num_envs=4, vectorization_mode="vector_entry_point", **kwargs)
    env.reset(seed=0)
    return env


def _fails(env, action, message):
    sim = env.unwrapped._sim
    before = (sim.q.clone(), sim.steps.clone())
    with pytest.raises(ValueError) as info:
        env.step(action)
    assert str(info.value) == message and "\n" not in message
    assert torch.equal(sim.q, before[0]) and torch.equal(sim.steps, before[1])  # no work done


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), "action: expected shape (2,) (controls u, v), got shape (3,)"),
        (np.zeros((1, 2)), "action: expected shape (2,) (controls u, v), got shape (1, 2)"),
        (0.1, "action: expected shape (2,) (controls u, v), got shape ()"),
        ("ab", "action: expected real numbers of shape (2,) (controls u, v), got str 'ab'"),
        ([0.1, None], "action: expected real numbers of shape (2,) (controls u, v), got list [0.1, None]"),
        (None, "action: expected real numbers of shape (2,) (controls u, v), got NoneType None"),
        ([[0.1], [0.1, 0.2]], "action: expected real numbers of shape (2,) (controls u, v), got [[0.1], [0.1, 0.2]]"),
        (np.array([True, False]), "action: expected real numbers of shape (2,) (controls u, v), got dtype bool"),
    ],
)
def test_single_env_bad_action(action, message):
    env = _single()
    _fails(env, action, message)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros((3, 2)), "actions: expected shape (4, 2) (num_envs=4 rows of controls u, v), got shape (3, 2)"),
        (np.zeros(2), "actions: expected shape (4, 2) (num_envs=4 rows of controls u, v), got shape (2,)"),
        (np.zeros(8), "actions: expected shape (4, 2) (num_envs=4 rows of controls u, v), got shape (8,)"),
        ("x", "actions: expected real numbers of shape (4, 2) (num_envs=4 rows of controls u, v), got str 'x'"),
    ],
)
def test_vector_env_bad_action(action, message):
    env = _vector()
    _fails(env, action, message)


def test_valid_actions_still_step():
    env = _single()
    for action in (np.array([0.1, 0.1], dtype=np.float32), [0.1, 0.1], torch.tensor([0.1, 0.1])):
        obs, reward, terminated, truncated, _ = env.step(action)
        assert obs.shape == (4,) and np.isfinite(reward) and not terminated and not truncated
    assert env.step(np.array([0, 0]))[0].shape == (4,)  # integers are real numbers too
    venv = _vector()
    for action in (np.full((4, 2), 0.1, dtype=np.float32), [[0.1, 0.1]] * 4, torch.full((4, 2), 0.1)):
        obs, reward, terminated, truncated, _ = venv.step(action)
        assert obs.shape == (4, 4) and np.isfinite(reward).all() and not terminated.any() and not truncated.any()


def test_non_finite_action_keeps_the_divergence_rule():
    """A NaN / inf control is taken and terminates that environment (state frozen, reward -100 n)."""
    env = _single()
    for bad in (np.nan, np.inf):
        env.reset(seed=0)
        state = env.unwrapped.state.clone()
        _, reward, terminated, truncated, _ = env.step(np.array([bad, 0.1]))
        assert terminated and not truncated and reward == -200.0
        assert torch.equal(env.unwrapped.state, state)
    venv = _vector()
    actions = np.full((4, 2), 0.1)
    actions[2, 1] = np.nan
    _, reward, terminated, _, _ = venv.step(actions)
    assert terminated.tolist() == [False, False, True, False] and reward[2] == -200.0


@pytest.mark.parametrize("key", ["plant_scale", "plant_params"])
def test_per_environment_values_of_the_wrong_length_name_the_parameter(key):
    message = f"{key}.gamma: per-environment parameters need 4 values each (num_envs), got 2: [1.0, 1.1]"
    with pytest.raises(ValueError) as info:
        gym.make_vec(BIO, num_envs=4, vectorization_mode="vector_entry_point", **{key: {"gamma": [1.0, 1.1]}})
    assert str(info.value) == message


def test_per_environment_values_messages():
    with pytest.raises(ValueError) as info:  # a long list: its shape, not its values
        _vector(plant_scale={"gamma": list(range(12))})
    assert str(info.value) == f"plant_scale.gamma: {NEED4}, got 12: shape (12,)"
    with pytest.raises(ValueError) as info:  # the wrong one of two is named
        _vector(plant_params={"gamma": [1.0] * 4}, plant_scale={"beta": [1.0, 1.1, 1.2]})
    assert str(info.value) == f"plant_scale.beta: {NEED4}, got 3: [1.0, 1.1, 1.2]"
    with pytest.raises(ValueError) as info:  # a reset's plant_params too
        _vector().reset(options={"plant_params": {"S": [1.0, 2.0]}})
    assert str(info.value) == f"plant_params.S: {NEED4}, got 2: [1.0, 2.0]"
    with pytest.raises(ValueError) as info:  # the single env is num_envs=1
        gym.make(BIO, plant_scale={"gamma": [1.0, 1.1]})
    need1 = "per-environment parameters need 1 values each (num_envs)"
    assert str(info.value) == f"plant_scale.gamma: {need1}, got 2: [1.0, 1.1]"


def test_valid_per_environment_values_still_work():
    env = _vector(plant_scale={"gamma": [1.0, 1.1, 1.2, 1.3]}, plant_params={"beta": [0.02] * 4})
    gamma = env.unwrapped._sim.plant.params["gamma"]
    nominal = env.nominal_plant.params["gamma"]
    torch.testing.assert_close(gamma.cpu(), nominal.cpu() * torch.tensor([1.0, 1.1, 1.2, 1.3], dtype=gamma.dtype))
    _, reward, terminated, _, _ = env.step(np.full((4, 2), 0.1))
    assert np.isfinite(reward).all() and not terminated.any()
