"""SDS as an action layer (``sdsnet.envs.SpeedFieldAction`` / ``SpeedFieldActionVector``): with the
proportional field as the policy it is the SDS loop of ``sdsnet.sim.rollout`` (Fig. 3's
approximate-feedback phase-end errors to 1e-9), ``feedback=False`` is the static controller, the vector
wrapper follows per-element plants and clears w on autoreset, ``learn=True`` teaches a learnt network,
a checkpoint's network loads, bad keywords are named, and ``sdsnet.envs`` needs no torchrl."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

import sdsnet.envs  # noqa: E402  (registers the ids)
from sdsnet.control import ProportionalField, SDSController, StaticController  # noqa: E402
from sdsnet.envs import SpeedFieldAction, SpeedFieldActionVector  # noqa: E402
from sdsnet.models import AnalyticInverse  # noqa: E402
from sdsnet.models.rbf import RBFInverse  # noqa: E402
from sdsnet.plants import Bioreactor  # noqa: E402
from sdsnet.sim import Protocol, rollout  # noqa: E402

F64 = torch.float64
Q0 = [0.0737, 0.8760]
SETPOINTS = [[0.1287, 0.8688], [0.1737, 0.7978]]
FIG3 = {"q0": Q0, "setpoints": SETPOINTS, "episode_s": 100.0, "dtype": "float64"}  # Fig. 3's protocol
SHORT = {**FIG3, "episode_s": 20.0}  # the same with 10 s phases (fewer steps, same checks)


def approximate() -> AnalyticInverse:
    """experiment=fig3's model: the analytic inverse with γ̃ = γ/1.13 (its true plant is the nominal one)."""
    return AnalyticInverse(Bioreactor().with_params(gamma=0.48 / 1.13))


def fig3_rollout(controller, plant=None, batch: int = 1, phase_s: float = 50.0):
    protocol = Protocol(
        q0=torch.tensor([Q0], dtype=F64).expand(batch, -1),
        setpoints=torch.tensor(SETPOINTS, dtype=F64).unsqueeze(1).expand(-1, batch, -1),
        phase_s=phase_s,
    )
    return rollout(plant or Bioreactor(), controller, protocol, record=True)


def proportional(obs: np.ndarray) -> np.ndarray:
    """The paper's speed field v = 0.3 (q* − q) from the observation [q, q*]."""
    n = obs.shape[-1] // 2
    return 0.3 * (obs[..., n:] - obs[..., :n])


def run_fig3(env, per_phase: int = 100) -> tuple[np.ndarray, torch.Tensor]:
    """The policy ``proportional`` over both phases of ``per_phase`` steps; returns the phase-end errors
    ``(P, n)`` in % and the states."""
    obs, _ = env.reset(seed=0)
    states, ends = [env.unwrapped.state.clone()], []
    for k in range(2 * per_phase):
        obs, _, terminated, _, _ = env.step(proportional(obs))
        assert not np.any(terminated)
        states.append(env.unwrapped.state.clone())
        if (k + 1) % per_phase == 0:
            q_star = torch.tensor(SETPOINTS[k // per_phase], dtype=F64)
            ends.append((100.0 * (states[-1] - q_star) / q_star).numpy())
    return np.stack(ends), torch.stack(states)


def test_proportional_field_through_the_wrapper_is_the_sds_rollout():
    """Fig. 3, approximate model with feedback: the wrapper's phase-end errors and states are the rollout's."""
    result = fig3_rollout(SDSController(approximate(), ProportionalField(0.3), gain=1.0, control_dt=0.5))
    env = SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0", **FIG3), model=approximate())  # gain: task.gain = 1
    ends, states = run_fig3(env)
    np.testing.assert_allclose(ends, result.phase_end_error_pct[:, 0].numpy(), rtol=0, atol=1e-9)
    torch.testing.assert_close(states, result.q[:, 0], rtol=0, atol=1e-12)
    assert np.abs(ends).max() < 0.01  # SDS removes the model error (the static controller: -47 %)


def test_feedback_false_is_the_static_controller():
    result = fig3_rollout(StaticController(approximate(), ProportionalField(0.3), control_dt=0.5), phase_s=10.0)
    env = SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0", **SHORT), model=approximate(), feedback=False)
    ends, _ = run_fig3(env, per_phase=20)
    np.testing.assert_allclose(ends, result.phase_end_error_pct[:, 0].numpy(), rtol=0, atol=1e-9)
    assert ends[0, 0] < -30.0  # the uncompensated model error (-47 % after Fig. 3's 50 s)
    assert not env.layer.w.abs().any()


def test_float32_observations_stay_close():
    """The default float32 observation rounds q; the loop stays within 1e-4 pp of the float64 one."""
    sds = SDSController(approximate(), ProportionalField(0.3), gain=1.0, control_dt=0.5)
    result = fig3_rollout(sds, phase_s=10.0)
    env = SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0", **{**SHORT, "dtype": "float32"}), model=approximate())
    ends, _ = run_fig3(env, per_phase=20)
    np.testing.assert_allclose(ends, result.phase_end_error_pct[:, 0].numpy(), rtol=0, atol=1e-4)
    assert env.action_space.dtype == np.float32 and env.action_space.shape == (2,)


def test_vector_wrapper_follows_per_element_plants_and_autoreset_clears_w():
    scale = [1.0, 1.1, 1.2]
    plant = Bioreactor().stacked([{"gamma": 0.48 * s} for s in scale])
    sds = SDSController(approximate(), ProportionalField(0.3), gain=1.0, control_dt=0.5)
    result = fig3_rollout(sds, plant=plant, batch=3, phase_s=10.0)
    env = gym.make_vec(
        "sdsnet/Bioreactor-v0", num_envs=3, vectorization_mode="vector_entry_point", plant_scale={"gamma": scale},
        **SHORT,
    )  # fmt: skip
    env = SpeedFieldActionVector(env, model=approximate(), gain=[1.0, 1.0, 1.0])
    obs, _ = env.reset(seed=0)
    for k in range(40):
        obs, _, terminated, truncated, info = env.step(proportional(obs))
        torch.testing.assert_close(env.unwrapped.state, result.q[k + 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["u"], result.u[k].numpy(), rtol=0, atol=1e-12)
    assert truncated.all() and env.layer.w.abs().min() > 0  # w compensates each plant's model error
    obs, reward, *_ = env.step(proportional(obs))  # NEXT_STEP: every environment starts a new episode
    np.testing.assert_array_equal(reward, 0.0)
    assert not env.layer.w.abs().any()  # ... with w = 0
    env.step(proportional(obs))
    assert not env.layer.w.abs().any()  # its first control instant does not integrate either


def test_learn_true_changes_a_learnt_network():
    network = RBFInverse(2, 2, [0.05, 0.55], [0.35, 0.95], qdot_scale=0.05, units=16)
    gen = torch.Generator().manual_seed(0)
    q = torch.tensor([0.05, 0.55], dtype=F64) + 0.3 * torch.rand(64, 2, generator=gen, dtype=F64)
    qdot = 0.05 * torch.randn(64, 2, generator=gen, dtype=F64)
    network.update(q, qdot, Bioreactor().inverse(q, qdot))  # a first guess, so that the controls are not all 0
    before = {k: v.clone() for k, v in network.state_dict().items()}
    env = SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0", **FIG3), model=network, learn=True)
    obs, _ = env.reset()
    for _ in range(3):
        obs, *_ = env.step(proportional(obs))
    after = network.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert "weight" in changed, changed  # the read-out W: (m, F)
    assert int(network.updates) == 1 + 3 and int(network.rejected) == 0  # the first guess, then one per step
    static = SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0", **FIG3), model=network)  # learn=False: untouched
    obs, _ = static.reset()
    frozen = {k: v.clone() for k, v in network.state_dict().items()}
    static.step(proportional(obs))
    assert all(torch.equal(frozen[k], v) for k, v in network.state_dict().items())


def test_checkpoint_loads_the_saved_network(tmp_path):
    from sdsnet.run.checkpoint import write_run_checkpoint

    network = approximate()
    cfg = {
        "seed": 0, "device": "cpu", "dtype": "float64",
        "plant": {"_target_": "sdsnet.plants.Bioreactor", "params": {"beta": 0.02, "gamma": 0.48, "S": 1.0}},
        "network": {"_target_": "sdsnet.models.AnalyticInverse"},
        "perturbation": {
            "_target_": "sdsnet.perturbations.ParameterMismatch", "model_params": {},
            "model_scale": {"gamma": 1 / 1.13}, "plant_params": {}, "plant_scale": {},
        },
        "sim": {"dt": 0.01, "control_dt": 0.5, "integrator": "euler", "measurement_noise": 0.0},
    }  # fmt: skip
    path = write_run_checkpoint(tmp_path / "checkpoint.pt", cfg, network, plant=Bioreactor())
    env = SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0", **FIG3), checkpoint=path)
    torch.testing.assert_close(env.layer.model.gamma, network.gamma, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="give one of them"):
        SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0"), model="analytic", checkpoint=path)


def test_every_plant_takes_the_wrapper_with_its_task_gain():
    from gymnasium.utils.env_checker import check_env

    for env_id in sdsnet.envs.ENV_IDS:
        with warnings.catch_warnings():  # the checker's advice (a wrapped env, an unnormalised Box) is noise here
            warnings.simplefilter("ignore")
            check_env(SpeedFieldAction(gym.make(env_id).unwrapped), skip_render_check=True)
        env = SpeedFieldAction(gym.make(env_id), v_bound=2.0)
        n = env.unwrapped.nominal_plant.n
        assert env.action_space.shape == (n,) and np.all(env.action_space.high == 2.0)
        obs, _ = env.reset(seed=1)
        obs, reward, terminated, truncated, info = env.step(np.zeros(n))
        assert obs.shape == (2 * n,) and np.isfinite(reward) and info["u"].shape == (env.layer.nominal.m,)
    assert float(SpeedFieldAction(gym.make("sdsnet/TwoLinkArm-v0")).layer.controller.gain) == 50.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"model": "exact"}, r"model='exact' is not known; allowed: \['analytic'\]"),
        ({"gain": -1.0}, "gain=-1.0 must be a number, finite and >= 0"),
        ({"gain": "abc"}, "gain='abc' must be"),
        ({"feedback": "yes"}, "feedback='yes' must be True or False"),
        ({"learn": True}, "learn=True needs a LearnedInverse model; got AnalyticInverse"),
        ({"v_bound": 0.0}, "v_bound=0.0 must be a number or 2 numbers, finite and > 0"),
        ({"v_bound": [1.0, 1.0, 1.0]}, r"v_bound=\[1.0, 1.0, 1.0\] must be a number or 2 numbers"),
        ({"gamma": 0.5}, "unknown keyword 'gamma'; allowed:"),
        ({"model": AnalyticInverse(sdsnet.plants.TwoLinkArm())}, "model: has n=4, m=2; the plant has n=2"),
    ],
)
def test_bad_keywords_name_the_key_the_value_and_what_is_allowed(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SpeedFieldAction(gym.make("sdsnet/Bioreactor-v0"), **kwargs)


def test_bad_env_is_named():
    with pytest.raises(ValueError, match="env must be an sdsnet PlantEnv"):
        SpeedFieldAction(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="gain=.* must be a number or 3 numbers"):
        SpeedFieldActionVector(
            gym.make_vec("sdsnet/Bioreactor-v0", num_envs=3, vectorization_mode="vector_entry_point"), gain=[1.0, 2.0]
        )


def test_sdsnet_envs_imports_without_torchrl(monkeypatch):
    """``sdsnet.envs`` (and its wrappers) never import torchrl: with torchrl unimportable it still works."""
    import sdsnet as package

    monkeypatch.setattr(package, "envs", package.envs)  # the package attribute comes back too
    saved = {k: v for k, v in sys.modules.items() if k.startswith("sdsnet.envs")}
    for name in saved:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "torchrl", None)
    monkeypatch.setitem(sys.modules, "tensordict", None)
    try:
        import sdsnet.envs as fresh

        env = fresh.SpeedFieldAction(fresh.PlantEnv("linear"))
        env.reset(seed=0)
        env.step(np.zeros(2))
        with pytest.raises(ImportError):
            import sdsnet.envs.torchrl  # noqa: F401
    finally:
        for name in [k for k in sys.modules if k.startswith("sdsnet.envs")]:
            del sys.modules[name]
        sys.modules.update(saved)
