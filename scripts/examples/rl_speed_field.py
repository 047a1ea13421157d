"""SDS as the action layer of a learning agent, on the bioreactor (``sdsnet.envs.SpeedFieldAction``).

(a) The paper's proportional field ``v = 0.3 (q* − q)`` as the "policy", through the wrapper on
    ``sdsnet/Bioreactor-v0`` with Fig. 3's protocol (q0 = [0.0737, 0.8760]; set-points
    [0.1287, 0.8688] for 50 s, then [0.1737, 0.7978] for 50 s; Euler dt = 0.01 s, control every
    0.5 s), is ``experiment=fig3``'s case ``approximate_feedback``: the true plant is the nominal one
    (γ = 0.48; ``perturbation.plant_scale`` is empty in ``conf/experiment/fig3.yaml``) and the model
    is the analytic inverse with γ̃ = γ/1.13 (``perturbation.model_scale.gamma``), SDS with Λ = 1.
    Fig. 3's four phase-end errors (c1, c2 at the end of each phase, %) are computed here with
    sdsnet's own rollout of that case (``sdsnet.run.builders.build`` + ``simulate``), and
    ``fig3_max_deviation_pp`` is the largest |difference| of the wrapper's from them.

(b) A linear policy on the features ``φ = [(q* − q)/0.1, (q* − c)/0.1, 1]`` (``c`` the centre of the
    task's set-point box; 10 parameters) is trained with evolution strategies (antithetic Gaussian
    perturbations, rank-centred fitness, Adam; common random episodes per generation; seeded) on
    the NOMINAL bioreactor to maximise the env's reward (minus the tracking error in %), twice:
    without the wrapper, the policy outputs the flows ``u = u_c + u_h tanh(θ φ)`` directly
    (``u_c = (0.8, 0)``, ``u_h = (0.6, 0.6)``, a box around the equilibrium flows of the set-point
    box), and with the wrapper, it outputs the desired velocity ``v = 0.1 tanh(θ φ)`` and SDS turns it
    into ``u`` around the nominal analytic inverse (``model="analytic"``, Λ = task.gain = 1). Both are
    evaluated on the nominal plant and on γ × 1.13 (the task's evaluation perturbation), the velocity
    policy through the wrapper with and without the dynamic feedback (``feedback=False``: static
    ``u = p(q, v)``), beside the hand-made proportional field: mean |e| (%, over the components, the
    steps and the random test episodes), |e| at the episode end, and Fig. 3's phase-end errors.

    Training episodes are 25 s (``--episode-s``), test episodes 50 s (the task's ``episode_s``); a policy's
    score is its mean reward per step, ``−100 n`` per step after a termination.

    python scripts/examples/rl_speed_field.py --seed 0      (about 1.5 min on 2 cores)
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np
import torch

import sdsnet.envs  # noqa: F401  (registers sdsnet/Bioreactor-v0)
from sdsnet.envs import SpeedFieldAction, SpeedFieldActionVector
from sdsnet.envs.gym import task_value
from sdsnet.models import AnalyticInverse
from sdsnet.plants import Bioreactor

ENV_ID = "sdsnet/Bioreactor-v0"
Q0 = [0.0737, 0.8760]
SETPOINTS = [[0.1287, 0.8688], [0.1737, 0.7978]]
FIG3 = {"q0": Q0, "setpoints": SETPOINTS, "episode_s": 100.0}  # the env keywords of Fig. 3's protocol
PHASE_STEPS = 100  # 50 s of 0.5 s control intervals
V_SCALE = 0.1  # |v| ≤ 0.1 /s: the velocity policy's range and the wrapper's Box
U_CENTRE, U_HALF = np.array([0.8, 0.0]), np.array([0.6, 0.6])  # the flow policy's range
FEATURE_SCALE = 0.1
PERTURBED = {"gamma": 1.13}  # the task's evaluation perturbation (conf/task/bioreactor.yaml)


# ------------------------------------------------------------------------------------------ (a)
def fig3_reference() -> np.ndarray:
    """experiment=fig3's approximate_feedback phase-end errors ``(2, 2)`` (%), from sdsnet's own rollout."""
    from sdsnet.run.builders import build, simulate
    from sdsnet.run.config import compose_config

    cfg = compose_config(["experiment=fig3", "output.tensorboard=false", "output.figure=false"])
    setup = build(cfg)
    result = simulate(cfg, setup, record=False)
    case = [c.name for c in setup.cases].index("approximate_feedback")
    return result.phase_end_error_pct[:, case].numpy()


def fig3_errors(env: gym.Env, policy) -> np.ndarray:  # noqa: ANN001 - obs (2n,) -> action
    """Fig. 3's protocol on a single env: the phase-end errors ``(2, 2)`` in % (from the observed state)."""
    obs, _ = env.reset(seed=0)
    ends = []
    for k in range(2 * PHASE_STEPS):
        obs, _, terminated, _, _ = env.step(policy(obs))
        if terminated:
            return np.full((2, 2), np.nan)
        if (k + 1) % PHASE_STEPS == 0:
            target = np.array(SETPOINTS[k // PHASE_STEPS])
            ends.append(100.0 * (obs[:2].astype(np.float64) - target) / target)
    return np.stack(ends)


def proportional(obs: np.ndarray) -> np.ndarray:
    """The paper's speed field ``v = 0.3 (q* − q)`` from observations ``[q, q*]`` (one or a batch)."""
    obs = np.asarray(obs, dtype=np.float64)
    return 0.3 * (obs[..., 2:] - obs[..., :2])


def part_a() -> None:
    reference = fig3_reference()
    model = AnalyticInverse(Bioreactor().with_params(gamma=0.48 / 1.13))  # fig3's "approximate" model
    print("(a) Fig. 3, approximate model (γ̃ = γ/1.13) on the nominal plant, SDS Λ = 1, v = 0.3 (q* − q)")
    print(f"    experiment=fig3 approximate_feedback (sdsnet rollout): {np.round(reference, 6).tolist()} %")
    deviations = {}
    for dtype in ("float32", "float64"):
        env = SpeedFieldAction(gym.make(ENV_ID, dtype=dtype, **FIG3), model=model, gain=1.0)
        ends = fig3_errors(env, proportional)
        deviations[dtype] = float(np.abs(ends - reference).max())
        print(f"    wrapper, {dtype} observations:                       {np.round(ends, 6).tolist()} %")
    print(f"fig3_max_deviation_pp: {deviations['float32']:.3g}")
    print(f"fig3_max_deviation_pp_float64_observations: {deviations['float64']:.3g}")


# ------------------------------------------------------------------------------------------ (b)
def features(obs: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``φ = [(q* − q)/0.1, (q* − c)/0.1, 1]``: ``(B, 5)`` for observations ``(B, 4)``."""
    obs = np.asarray(obs, dtype=np.float64)
    q, q_star = obs[:, :2], obs[:, 2:]
    ones = np.ones((obs.shape[0], 1))
    return np.concatenate(((q_star - q) / FEATURE_SCALE, (q_star - centre) / FEATURE_SCALE, ones), axis=1)


def actions(theta: np.ndarray, obs: np.ndarray, kind: str, centre: np.ndarray) -> np.ndarray:
    """Row b's action from its parameters ``theta[b]: (2, 5)``: flows (``kind="u"``) or velocities (``"v"``)."""
    z = np.tanh(np.einsum("bij,bj->bi", theta, features(obs, centre)))
    return U_CENTRE + U_HALF * z if kind == "u" else V_SCALE * z


def make_env(kind: str, num_envs: int, feedback: bool = True, plant_scale: dict | None = None, **kw):  # noqa: ANN003, ANN201
    """A vector env of ``num_envs`` bioreactors; for ``kind="v"`` through the SDS wrapper (nominal analytic model)."""
    env = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", plant_scale=plant_scale,
                       **kw)  # fmt: skip
    if kind == "v":
        env = SpeedFieldActionVector(env, model="analytic", feedback=feedback, v_bound=V_SCALE)
    return env


def episodes(env, policy, q0: np.ndarray, q_star: np.ndarray, steps: int):  # noqa: ANN001, ANN201
    """Row b runs from ``q0[b]`` towards ``q_star[b]`` for ``steps`` steps with ``policy: obs (B, 4) -> (B, 2)``.
    Returns ``(B,)`` arrays: the mean reward per step (a terminated episode scores ``−100 n`` per remaining
    step), mean |e| and end |e| in % (``NaN`` where it terminated), and whether it terminated."""
    obs, _ = env.reset(options={"q0": q0, "q_star": q_star})
    total, abs_sum = np.zeros(len(q0)), np.zeros(len(q0))
    alive = np.ones(len(q0), dtype=bool)
    for _ in range(steps):
        obs, reward, terminated, _, _ = env.step(policy(obs))
        reward = np.asarray(reward, dtype=np.float64)
        total += np.where(alive, reward, -200.0)
        abs_sum += np.where(alive, -reward, 0.0)
        alive &= ~terminated
    return total / steps, np.where(alive, abs_sum / steps, np.nan), np.where(alive, -reward, np.nan), ~alive


def draw_episodes(rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` start states and set-points drawn uniformly from the task's boxes."""
    low, high = np.array(task_value("bioreactor", "start_low")), np.array(task_value("bioreactor", "start_high"))
    s_low = np.array(task_value("bioreactor", "setpoint_low"))
    s_high = np.array(task_value("bioreactor", "setpoint_high"))
    return rng.uniform(low, high, (count, 2)), rng.uniform(s_low, s_high, (count, 2))


def train(kind: str, args: argparse.Namespace, centre: np.ndarray) -> np.ndarray:
    """Evolution strategies on the nominal plant: the policy parameters ``(2, 5)`` after ``args.generations``."""
    rng = np.random.default_rng(args.seed)
    dim, pairs, per = 10, args.pairs, args.episodes
    candidates = 2 * pairs + 1  # + the current mean, to report it
    env = make_env(kind, candidates * per, episode_s=args.episode_s)
    steps = round(args.episode_s / 0.5)
    theta, m, v = np.zeros(dim), np.zeros(dim), np.zeros(dim)
    beta1, beta2 = 0.9, 0.999
    for g in range(1, args.generations + 1):
        eps = rng.standard_normal((pairs, dim))
        pop = np.concatenate((theta + args.sigma * eps, theta - args.sigma * eps, theta[None]))
        q0, q_star = draw_episodes(rng, per)  # the same episodes for every candidate (common random numbers)
        rows = np.repeat(pop, per, axis=0).reshape(-1, 2, 5)

        def policy(obs: np.ndarray, rows: np.ndarray = rows) -> np.ndarray:
            return actions(rows, obs, kind, centre)

        score, *_ = episodes(env, policy, np.tile(q0, (candidates, 1)), np.tile(q_star, (candidates, 1)), steps)
        fitness = score.reshape(candidates, per).mean(1)
        ranks = np.empty(2 * pairs)
        ranks[np.argsort(fitness[:-1])] = np.linspace(-0.5, 0.5, 2 * pairs)
        grad = (ranks[:pairs] - ranks[pairs:]) @ eps / (2 * pairs * args.sigma)
        m = beta1 * m + (1 - beta1) * grad
        v = beta2 * v + (1 - beta2) * grad**2
        theta = theta + args.lr * (m / (1 - beta1**g)) / (np.sqrt(v / (1 - beta2**g)) + 1e-8)
        if g == 1 or g % 10 == 0 or g == args.generations:
            print(f"    {kind}-policy generation {g:3d}: mean |e| of the current policy {-fitness[-1]:7.3f} %")
    return theta.reshape(2, 5)


def evaluate(theta: np.ndarray | None, kind: str, feedback: bool, plant_scale: dict | None, test, centre) -> dict:  # noqa: ANN001
    """Mean |e|, end |e| over the test episodes and Fig. 3's phase-end errors of one controller on one plant;
    ``theta=None`` is the proportional field ``v = 0.3 (q* − q)`` (``kind="v"``)."""
    q0, q_star = test
    env = make_env(kind, len(q0), feedback=feedback, plant_scale=plant_scale, episode_s=50.0)
    if theta is None:
        policy = proportional
    else:
        rows = np.broadcast_to(theta, (len(q0), 2, 5))

        def policy(obs: np.ndarray) -> np.ndarray:
            return actions(rows, obs, kind, centre)

    _, mean_e, end_e, diverged = episodes(env, policy, q0, q_star, 100)
    single = gym.make(ENV_ID, plant_scale=plant_scale, **FIG3)
    if kind == "v":
        single = SpeedFieldAction(single, model="analytic", feedback=feedback, v_bound=V_SCALE)
    return {
        "mean": float(np.nanmean(mean_e)), "end": float(np.nanmean(end_e)), "diverged": int(diverged.sum()),
        "fig3": fig3_errors(single, lambda obs: policy(np.asarray(obs)[None])[0]),
    }  # fmt: skip


def part_b(args: argparse.Namespace) -> None:
    low, high = task_value("bioreactor", "setpoint_low"), task_value("bioreactor", "setpoint_high")
    centre = 0.5 * (np.array(low) + np.array(high))
    print(f"(b) evolution strategies on the nominal bioreactor: {args.generations} generations, "
          f"{2 * args.pairs} candidates x {args.episodes} episodes of {args.episode_s:g} s, sigma {args.sigma}, "
          f"lr {args.lr}")  # fmt: skip
    start = time.perf_counter()
    theta_u = train("u", args, centre)
    theta_v = train("v", args, centre)
    print(f"    training: {time.perf_counter() - start:.1f} s")
    test = draw_episodes(np.random.default_rng(10_000 + args.seed), args.test_episodes)
    rows = [
        ("no wrapper: learnt u-policy", theta_u, "u", True),
        ("wrapper static: learnt v-policy", theta_v, "v", False),
        ("wrapper SDS: learnt v-policy", theta_v, "v", True),
        ("wrapper static: v = 0.3 (q* - q)", None, "v", False),
        ("wrapper SDS: v = 0.3 (q* - q)", None, "v", True),
    ]
    print(f"\n    tracking errors in %: mean |e| and end |e| over {args.test_episodes} random 50 s test episodes "
          "(start and set-point from the task's boxes), Fig. 3's phase-end errors (c1, c2 at 50 s, 100 s)")  # fmt: skip
    header = f"    {'controller':34s} {'plant':12s} {'mean |e|':>9s} {'end |e|':>9s} {'div':>4s}   fig3 phase 1 (c1, c2)   fig3 phase 2 (c1, c2)"  # noqa: E501
    print(header)
    print("    " + "-" * (len(header) - 4))
    for plant_name, scale in (("nominal", None), ("gamma x1.13", PERTURBED)):
        for label, theta, kind, feedback in rows:
            r = evaluate(theta, kind, feedback, scale, test, centre)
            f = r["fig3"]
            print(f"    {label:34s} {plant_name:12s} {r['mean']:9.3f} {r['end']:9.3f} {r['diverged']:4d}   "
                  f"{f[0, 0]:9.3f} {f[0, 1]:9.3f}   {f[1, 0]:9.3f} {f[1, 1]:9.3f}")  # fmt: skip
    print(f"\n    learnt u-policy θ:\n{np.round(theta_u, 3)}\n    learnt v-policy θ:\n{np.round(theta_v, 3)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0, help="the ES noise and the episodes (default 0)")
    parser.add_argument("--generations", type=int, default=60)
    parser.add_argument("--pairs", type=int, default=12, help="antithetic pairs per generation")
    parser.add_argument("--episodes", type=int, default=8, help="episodes per candidate and generation")
    parser.add_argument("--episode-s", type=float, default=25.0, help="training episode length (s)")
    parser.add_argument("--sigma", type=float, default=0.2, help="ES perturbation std")
    parser.add_argument("--lr", type=float, default=0.1, help="Adam step")
    parser.add_argument("--test-episodes", type=int, default=64)
    parser.add_argument("--skip-a", action="store_true", help="only part (b)")
    parser.add_argument("--skip-b", action="store_true", help="only part (a)")
    args = parser.parse_args()
    if args.seed < 0 or args.generations < 1 or args.pairs < 1 or args.episodes < 1:
        parser.error("--seed must be >= 0 and --generations, --pairs, --episodes >= 1")
    sys.stdout.reconfigure(line_buffering=True)  # progress lines show up at once in a pipe too
    print("command: python " + " ".join(sys.argv))
    torch.manual_seed(args.seed)
    start = time.perf_counter()
    if not args.skip_a:
        part_a()
    if not args.skip_b:
        part_b(args)
    print(f"wall_s: {time.perf_counter() - start:.1f}")


if __name__ == "__main__":
    main()
