"""Learned inverse-dynamics networks (RBF, CMAC, LLM, MLP, the PDA map): one contract over a registry.

The oracle is the bioreactor's exact inverse ``Bioreactor().inverse(q, q̇)`` on its operating
region c1 ∈ [0.05, 0.35], c2 ∈ [0.55, 0.95] with q̇ uniform in ±0.05 (``qdot_scale=0.05``).
"""

from __future__ import annotations

import functools
import io
import math

import pytest
import torch
from conftest import compose_cfg
from hydra.utils import instantiate

from sdsnet.models.base import Journal, LearnedInverse
from sdsnet.models.cmac import CMACInverse
from sdsnet.models.llm import LLMInverse
from sdsnet.models.lwpr import LWPRInverse
from sdsnet.models.mlp import MLPInverse
from sdsnet.models.pda import PDAMap
from sdsnet.models.rbf import RBFInverse
from sdsnet.plants import Bioreactor

F64 = torch.float64
LOW, HIGH = [0.05, 0.55], [0.35, 0.95]
QDOT = 0.05


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """These batches are small (256 × a few hundred features): intra-op threads buy nothing, and on a
    shared 2-core machine a busy second core makes every OpenMP region wait (10–30× slower runs)."""
    assert torch.get_num_threads() == 1  # the whole suite runs on one thread (conftest.py: pytorch#142815)
    yield


# name -> (class, {input: constructor kwargs}); the kwargs are what the fit test uses
NETWORKS: dict[str, tuple[type[LearnedInverse], dict[str, dict]]] = {
    "rbf": (RBFInverse, {"affine": {"units": 64}, "generic": {"units": 81}}),
    "cmac": (CMACInverse, {"affine": {"tilings": 16, "resolution": 8}, "generic": {"tilings": 16, "resolution": 4}}),
    "llm": (LLMInverse, {"affine": {"units": 144, "t_max": 150}, "generic": {"units": 256, "t_max": 150}}),
    "mlp": (
        MLPInverse,
        {
            "affine": {"optimizer": functools.partial(torch.optim.Adam, lr=1e-2)},
            "generic": {"optimizer": functools.partial(torch.optim.Adam, lr=1e-2)},
        },
    ),
    # the PDA map's read-out is affine in q̇ (no generic input); the main job's smooth read-out
    "pda": (
        PDAMap,
        {"affine": {"units": 49, "anneal_steps": 20000, "fit": "correlation", "readout": "smooth", "local_q": True}},
    ),
    # LWPR with its shipped defaults (fields added on demand, up to 100)
    "lwpr": (LWPRInverse, {"affine": {}, "generic": {}}),
}
# the other structural options, for the contract tests (not the fit)
VARIANTS: dict[str, tuple[type[LearnedInverse], dict]] = {
    "rbf_data_lms": (RBFInverse, {"units": 30, "centres": "data", "update": "lms", "lr": 1.0}),
    "rbf_constant": (RBFInverse, {"units": 16, "local": "constant"}),
    "cmac_hashing": (
        CMACInverse,
        {"tilings": 8, "resolution": 6, "hashing": True, "memory": 512, "offsets": "uniform"},
    ),
    "llm_graph": (LLMInverse, {"units": 40, "topology": "graph", "sigma_i": 10.0, "sigma_f": 0.01}),
    "mlp_relu_sgd": (
        MLPInverse,
        {
            "hidden": [16],
            "activation": "relu",
            "optimizer": functools.partial(torch.optim.SGD, lr=1e-2, momentum=0.9),
            "steps_per_update": 2,
        },
    ),
    "pda_nearest": (PDAMap, {"units": 30, "fit": "connections", "readout": "nearest", "blend": 1}),
    "pda_gng": (PDAMap, {"units": 30, "gdl": "gng", "fit": "correlation", "readout": "smooth", "local_q": True}),
    # full metric, constant P_k per field, few slots (creation refused once full), pruning at every overlap
    "lwpr_full_linear": (
        LWPRInverse,
        {"max_units": 12, "diag_only": False, "local": "linear", "w_prune": 0.5, "init_alpha": 1.0},
    ),
    # the reference algorithm one pair at a time (in C on the CPU), with a full metric and pruning
    "lwpr_sequential": (LWPRInverse, {"update": "sequential", "max_units": 40, "diag_only": False, "w_prune": 0.6}),
}

# (name, input) -> (learn calls of batch 256, relative RMS error the trained net must stay below).
# Measured (seeded, float64; relative RMS error before learning: 1.0 for the zero-initialised local
# models, 0.96 / 1.02 for the MLP): rbf 0.0034 / 0.0105, cmac 0.0074 / 0.027, llm 0.012 / 0.016,
# mlp 0.017 / 0.018 (affine / generic), the PDA map (49 nodes, smooth read-out, local_q) 0.021, lwpr
# (shipped defaults: 23 / 100 fields) 0.0195 / 0.0238; the bounds leave a factor of 2.2-3.
FIT = {
    ("rbf", "affine"): (300, 0.01),
    ("rbf", "generic"): (150, 0.025),
    ("cmac", "affine"): (300, 0.02),
    ("cmac", "generic"): (300, 0.06),
    ("llm", "affine"): (150, 0.03),
    ("llm", "generic"): (150, 0.035),
    ("mlp", "affine"): (400, 0.04),
    ("mlp", "generic"): (400, 0.045),
    ("pda", "affine"): (150, 0.05),
    ("lwpr", "affine"): (150, 0.045),
    ("lwpr", "generic"): (150, 0.055),
}


def inputs(cls: type[LearnedInverse]) -> tuple[str, ...]:
    return ("affine",) if cls is PDAMap else ("affine", "generic")


CASES = [(name, inp) for name, (cls, _) in NETWORKS.items() for inp in inputs(cls)]
CASE_IDS = [f"{name}-{inp}" for name, inp in CASES]
ALL = CASES + [(name, inp) for name, (cls, _) in VARIANTS.items() for inp in inputs(cls)]
ALL_IDS = [f"{name}-{inp}" for name, inp in ALL]


def make(name: str, input: str, seed: int = 0) -> LearnedInverse:
    if name in NETWORKS:
        cls, kwargs = NETWORKS[name][0], NETWORKS[name][1][input]
    else:
        cls, kwargs = VARIANTS[name]
    return cls(2, 2, LOW, HIGH, input=input, seed=seed, qdot_scale=QDOT, **kwargs)


def sample(gen: torch.Generator, batch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``q`` uniform in the region, ``q̇`` uniform in ±0.05, ``u`` the exact inverse."""
    low, high = torch.tensor(LOW, dtype=F64), torch.tensor(HIGH, dtype=F64)
    q = low + (high - low) * torch.rand(batch, 2, generator=gen, dtype=F64)
    qdot = QDOT * (2.0 * torch.rand(batch, 2, generator=gen, dtype=F64) - 1.0)
    return q, qdot, Bioreactor().inverse(q, qdot)


def relative_error(net: LearnedInverse, seed: int = 123, batch: int = 4096) -> float:
    """``‖p − p_true‖_rms / ‖p_true‖_rms`` on fresh samples."""
    q, qdot, u = sample(torch.Generator().manual_seed(seed), batch)
    with torch.no_grad():
        p = net(q, qdot)
    return float((p - u).pow(2).mean().sqrt() / u.pow(2).mean().sqrt())


def train(net: LearnedInverse, calls: int, batch: int = 256, seed: int = 1) -> None:
    gen = torch.Generator().manual_seed(seed)
    for _ in range(calls):
        stats = net.update(*sample(gen, batch))
        assert stats["rejected"] == 0.0


def tensors(net: LearnedInverse) -> dict[str, torch.Tensor]:
    return {k: v for k, v in net.state_dict().items() if isinstance(v, torch.Tensor)}


def assert_state_finite(net: LearnedInverse) -> None:
    for key, value in tensors(net).items():
        if value.is_floating_point():
            assert torch.isfinite(value).all(), key


# ------------------------------------------------------------------------------------------ (a) fit
# LWPR's generic fit fills its 100 fields (7 s): it runs with -m slow, the affine default by default
FIT_CASES = [
    pytest.param(name, inp, id=f"{name}-{inp}", marks=[pytest.mark.slow] if (name, inp) == ("lwpr", "generic") else [])
    for name, inp in CASES
]


@pytest.mark.parametrize(("name", "input"), FIT_CASES)
def test_learns_bioreactor_inverse(name, input):
    net = make(name, input)
    calls, tol = FIT[(name, input)]
    before = relative_error(net)
    assert before > 0.5, f"an untrained {name} already predicts the inverse ({before:.3f}): the test means nothing"
    gen = torch.Generator().manual_seed(1)
    losses = [net.update(*sample(gen, 256))["loss"] for _ in range(calls)]
    after = relative_error(net)
    assert after < tol, f"{name}/{input}: relative RMS error {after:.4f} (before {before:.3f}), bound {tol}"
    assert losses[-1] < 0.01 * losses[0]  # the reported loss (before each step) falls too
    assert int(net.updates) == calls and int(net.rejected) == 0


# -------------------------------------------------------------------------------- (b) save / restore
@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
@pytest.mark.parametrize("fresh_seed", [0, 7], ids=["same_seed", "other_seed"])
@pytest.mark.parametrize("calls", [0, 5], ids=["untrained", "trained"])
def test_save_restore_is_bit_identical(name, input, fresh_seed, calls):
    net = make(name, input)
    train(net, calls)
    buffer = io.BytesIO()
    torch.save(net.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    # a fresh instance, even one built with another seed, holds nothing the checkpoint does not restore
    fresh = make(name, input, seed=fresh_seed)
    fresh.load_state_dict(state)
    q, qdot, u = sample(torch.Generator().manual_seed(5), 64)
    assert torch.equal(fresh(q, qdot), net(q, qdot))
    assert fresh.num_units() == net.num_units()
    stats_a, stats_b = net.update(q, qdot, u), fresh.update(q, qdot, u)  # continuation
    assert stats_a == stats_b
    assert torch.equal(fresh(q, qdot), net(q, qdot))
    a, b = tensors(net), tensors(fresh)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_mlp_optimizer_state_is_in_the_checkpoint():
    net = make("mlp", "affine")
    assert not [k for k in net.state_dict() if k.startswith("optim_")]  # nothing before the first step
    train(net, 3)
    keys = [k for k in net.state_dict() if k.startswith("optim_")]
    assert any(k.endswith("_exp_avg") for k in keys) and any(k.endswith("_step") for k in keys)
    buffer = io.BytesIO()
    torch.save(net.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)  # tensors only, no pickled optimizer
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    fresh = make("mlp", "affine")
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh.optimizer.state_dict()["state"], net.optimizer.state_dict()["state"])
    # Adam without its moments would take a different step: continuation must match bit for bit
    q, qdot, u = sample(torch.Generator().manual_seed(9), 32)
    net.update(q, qdot, u)
    fresh.update(q, qdot, u)
    assert torch.equal(fresh(q, qdot), net(q, qdot))
    # loading an earlier (stepless) state drops the optimizer buffers again
    fresh.load_state_dict(make("mlp", "affine").state_dict())
    assert not [k for k in fresh.state_dict() if k.startswith("optim_")] and not fresh.optimizer.state


# ------------------------------------------------------------------------ (c) batch, dtype, device
@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_batch_independence_and_shapes(name, input):
    net = make(name, input)
    train(net, 3)
    q, qdot, _ = sample(torch.Generator().manual_seed(3), 12)
    out = net(q, qdot)
    assert out.shape == (12, 2) and out.dtype == F64
    rows = torch.cat([net(q[i : i + 1], qdot[i : i + 1]) for i in range(12)])
    torch.testing.assert_close(rows, out, rtol=1e-12, atol=1e-12)
    assert net.coverage(q).shape == (12,)
    assert isinstance(net.num_units(), int) and net.num_units() > 0


@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_float32(name, input):
    net = make(name, input)
    train(net, 2)
    net = net.to(dtype=torch.float32)
    q, qdot, u = (t.float() for t in sample(torch.Generator().manual_seed(4), 64))
    stats = net.update(q, qdot, u)
    assert stats["rejected"] == 0.0 and math.isfinite(stats["loss"])
    out = net(q, qdot)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    assert net.coverage(q).dtype == torch.float32


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_cuda_matches_cpu(name, input):
    cpu, gpu = make(name, input), make(name, input).to("cuda")
    gen = torch.Generator().manual_seed(6)
    for _ in range(3):
        batch = sample(gen, 128)
        cpu.update(*batch)
        stats = gpu.update(*(t.cuda() for t in batch))
        assert stats["rejected"] == 0.0
    q, qdot, _ = sample(gen, 64)
    out = gpu(q.cuda(), qdot.cuda())
    assert out.device.type == "cuda"
    torch.testing.assert_close(out.cpu(), cpu(q, qdot), rtol=1e-6, atol=1e-8)
    assert gpu.coverage(q.cuda()).device.type == "cuda"


# ------------------------------------------------------------------------------- (d) determinism
@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_same_seed_same_parameters(name, input):
    a, b = make(name, input, seed=3), make(name, input, seed=3)
    train(a, 4)
    train(b, 4)
    ta, tb = tensors(a), tensors(b)
    for key in ta:
        assert torch.equal(ta[key], tb[key]), key


# --------------------------------------------------------------------- (e) far outside, coverage
@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_far_outside_is_finite_and_uncovered(name, input):
    net = make(name, input)
    train(net, 10)
    far_q = torch.tensor([[100.0, 100.0], [-100.0, 100.0], [1e6, -1e6]], dtype=F64)
    far_qdot = torch.tensor([[1e3, 1e3], [-1e3, 1e3], [1e3, -1e3]], dtype=F64)
    assert torch.isfinite(net(far_q, far_qdot)).all()
    q, _, _ = sample(torch.Generator().manual_seed(8), 256)
    inside, outside = net.coverage(q), net.coverage(far_q)
    for cov in (inside, outside):
        assert ((cov >= 0) & (cov <= 1)).all()
    assert inside.mean() > 0.5
    assert outside.max() < 0.01 < inside.mean()
    untrained = make(name, input).coverage(q)
    assert untrained.max() == 0.0  # no data seen, nothing covered


# ------------------------------------------------------------------------------ (f) update guard
@pytest.mark.parametrize("read_back", [True, False], ids=["cpu-read", "where"])
@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_update_guard_filters_and_rejects(name, input, read_back, monkeypatch):
    monkeypatch.setattr(Journal, "read_back_on_cpu", read_back)  # False: the GPU's way (no host read)
    net = make(name, input)
    train(net, 2)
    q, qdot, u = sample(torch.Generator().manual_seed(10), 16)
    u_bad = u.clone()
    u_bad[3, 0] = math.inf
    u_bad[5, 1] = math.nan
    stats = net.update(q, qdot, u_bad)  # the two bad rows are filtered, the rest learnt
    assert stats["rejected"] == 0.0 and math.isfinite(stats["loss"])
    assert_state_finite(net)
    stats = net.update(q, qdot, torch.full_like(u, math.inf))  # nothing left: rejected
    assert stats == {"rejected": 1.0} and int(net.rejected) == 1
    before = net(q, qdot)
    stats = net.update(q, qdot, torch.full_like(u, 1e300))  # finite but overflowing: undone if it breaks
    assert_state_finite(net)
    if stats["rejected"]:
        assert torch.equal(net(q, qdot), before)
    net.update(q, qdot, u)  # and it still learns afterwards
    assert_state_finite(net)
    assert torch.isfinite(net(q, qdot)).all()


@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_pairs_outside_the_region_are_not_learnt(name, input):
    net = make(name, input)
    train(net, 2)
    q, qdot, u = sample(torch.Generator().manual_seed(12), 32)
    below = q.clone()
    below[:, 1] = 0.2  # c2 under the region: clamped, these actions would be credited to the boundary
    before = {k: v.clone() for k, v in tensors(net).items()}
    stats = net.update(below, qdot, u)
    assert stats["outside"] == 1.0 and math.isfinite(stats["loss"])
    for key, value in tensors(net).items():
        if key != "updates":
            assert torch.equal(value, before[key]), key
    # q̇ beyond ±qdot_scale leaves the generic input's box; the affine input is linear in q̇, unbounded
    assert net.update(q, 10.0 * qdot.sign() * QDOT, u)["outside"] == (1.0 if input == "generic" else 0.0)
    # a half-outside batch is the same step as its inside half alone
    twin = make(name, input)
    twin.load_state_dict(net.state_dict())
    mixed = torch.cat((q[:16], below[16:]))
    assert net.update(mixed, qdot, u)["outside"] == 0.5
    twin.update(q[:16], qdot[:16], u[:16])
    a, b = tensors(net), tensors(twin)
    for key in a:
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize(("name", "input"), ALL, ids=ALL_IDS)
def test_masked_pairs_are_left_out_without_reading_back(name, input):
    """``update_tensors(..., mask)``: the step of the unmasked pairs alone (rows of inactive plants are left
    out without indexing); the statistics stay tensors; an empty mask changes and counts nothing."""
    net = make(name, input)
    train(net, 2)
    twin = make(name, input)
    twin.load_state_dict(net.state_dict())
    q, qdot, u = sample(torch.Generator().manual_seed(13), 48)
    mask = torch.rand(48, generator=torch.Generator().manual_seed(14)) < 0.6
    u[~mask] = math.nan  # whatever the masked rows hold
    stats = net.update_tensors(q, qdot, u, mask=mask)
    assert all(isinstance(v, torch.Tensor) for v in stats.values()) and float(stats["rejected"]) == 0.0
    twin.update(q[mask], qdot[mask], u[mask])
    a, b = tensors(net), tensors(twin)
    for key in a:
        # the same step; the sums over the batch may group differently (matrix products) by an ulp
        torch.testing.assert_close(a[key], b[key], rtol=1e-12, atol=1e-15, msg=key)
    before = {k: v.clone() for k, v in tensors(net).items()}
    assert float(net.update_tensors(q, qdot, u, mask=torch.zeros(48, dtype=torch.bool))["rejected"]) == 0.0
    for key, value in tensors(net).items():
        assert torch.equal(value, before[key]), key


class _OldStyle(LearnedInverse):
    """A network written to the older contract: ``learn(q, qdot, u)``, no mask, no journal."""

    def __init__(self) -> None:
        super().__init__(2, 2, LOW, HIGH)
        self.register_buffer("w", torch.zeros(2, 2, dtype=F64))

    def forward(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        return qdot @ self.w.T

    def learn(self, q: torch.Tensor, qdot: torch.Tensor, u: torch.Tensor) -> dict[str, float]:
        self.w += (u.T @ u) / q.shape[0]
        return {"rows": float(q.shape[0])}

    def coverage(self, q: torch.Tensor) -> torch.Tensor:
        return torch.ones(q.shape[0], dtype=q.dtype)


def test_a_network_without_mask_is_still_guarded():
    net = _OldStyle()
    q, qdot, u = sample(torch.Generator().manual_seed(15), 8)
    mask = torch.tensor([True, False] * 4)
    assert net.update(q, qdot, u, mask=mask) == {"rows": 4.0, "rejected": 0.0}  # the rows indexed out
    before = net.w.clone()
    assert net.update(q, qdot, torch.full_like(u, 1e308))["rejected"] == 1.0  # overflows: undone
    assert torch.equal(net.w, before) and int(net.rejected) == 1 and int(net.updates) == 1


def test_first_mlp_update_rejected_drops_optimizer_state():
    # the optimizer buffers appear with the first step; undoing that step must remove them again
    net = make("mlp", "affine")
    q, qdot, u = sample(torch.Generator().manual_seed(11), 16)
    assert net.update(q, qdot, torch.full_like(u, 1e300))["rejected"] == 1.0
    assert not [k for k in net.state_dict() if k.startswith("optim_")]
    assert net.update(q, qdot, u)["rejected"] == 0.0


# --------------------------------------------------------------------------- (g) hyper-parameters
BAD = [
    (RBFInverse, {"units": 0}, "units"),
    (RBFInverse, {"centres": "random"}, "centres"),
    (RBFInverse, {"overlap": -1.0}, "overlap"),
    (RBFInverse, {"update": "sgd"}, "update"),
    (RBFInverse, {"lr": -1.0}, "lr"),
    (RBFInverse, {"forgetting": 0.0}, "forgetting"),
    (RBFInverse, {"ridge": 0.0}, "ridge"),
    (RBFInverse, {"local": "quadratic"}, "local"),
    (RBFInverse, {"units": 10**6}, "units"),  # RLS over 3·10⁶ features
    (CMACInverse, {"tilings": 0}, "tilings"),
    (CMACInverse, {"resolution": 0}, "resolution"),
    (CMACInverse, {"beta": 0.0}, "beta"),
    (CMACInverse, {"beta": 1.5}, "beta"),
    (CMACInverse, {"hashing": True, "memory": 0}, "memory"),
    (CMACInverse, {"offsets": "random"}, "offsets"),
    (CMACInverse, {"resolution": 10**4}, "resolution"),  # table too large without hashing
    (LLMInverse, {"units": 0}, "units"),
    (LLMInverse, {"topology": "ring"}, "topology"),
    (LLMInverse, {"eps_i": 0.0}, "eps_i"),
    (LLMInverse, {"eps_out_f": 2.0}, "eps_out_f"),
    (LLMInverse, {"sigma_f": 0.0}, "sigma_f"),
    (LLMInverse, {"t_max": 0}, "t_max"),
    (MLPInverse, {"hidden": [64, 0]}, "hidden"),
    (MLPInverse, {"activation": "sigmoid"}, "activation"),
    (MLPInverse, {"steps_per_update": 0}, "steps_per_update"),
    (MLPInverse, {"optimizer": "adam"}, "optimizer"),
]


@pytest.mark.parametrize(("cls", "kwargs", "key"), BAD, ids=[f"{c.__name__}-{k}" for c, _, k in BAD])
def test_bad_hyperparameter_names_the_key(cls, kwargs, key):
    with pytest.raises(ValueError, match=rf"network\.{key}="):
        cls(2, 2, LOW, HIGH, **kwargs)


@pytest.mark.parametrize("cls", [RBFInverse, CMACInverse, LLMInverse, MLPInverse, LWPRInverse])
def test_base_arguments_checked(cls):
    with pytest.raises(ValueError, match="network.input"):
        cls(2, 2, LOW, HIGH, input="quadratic")
    with pytest.raises(ValueError, match="region_low"):
        cls(2, 2, HIGH, LOW)


# ------------------------------------------------------------------------------------- configs
@pytest.mark.parametrize("option", ["rbf", "cmac", "llm", "mlp", "lwpr"])
def test_config_instantiates_and_learns(option):
    cfg = compose_cfg([f"network={option}", "experiment=learn"]).network  # as a run composes it
    assert cfg.input == "affine" and cfg.seed == 0  # the run's seed (seed: ${seed})
    assert not {"n", "m", "region_low", "region_high"} & set(cfg)  # runtime sizes are not in the YAML
    net = instantiate(cfg, n=2, m=2, region_low=LOW, region_high=HIGH)
    assert isinstance(net, NETWORKS[option][0])
    assert net.input == "affine" and net.qdot_scale.tolist() == [QDOT, QDOT]
    # the shipped defaults learn: a quarter of the fit budget in batches of 64 gets within 10 %
    train(net, 100, batch=64)
    assert relative_error(net) < 0.1


def test_rbf_reuses_its_activations_only_while_they_are_the_same():
    """RBF keeps the last φ̄ (the controller reads it twice per step at one state): the same numbers as
    computing them again, and a change of the state or of the centres computes them anew."""
    from sdsnet.models.rbf import RBFInverse

    gen = torch.Generator().manual_seed(0)
    net = RBFInverse(2, 2, [0.0, 0.0], [1.0, 1.0], units=16, seed=0)
    net.weight.copy_(torch.randn(net.weight.shape, generator=gen, dtype=torch.float64))
    q = torch.rand(32, 2, generator=gen, dtype=torch.float64)
    qdot = torch.rand(32, 2, generator=gen, dtype=torch.float64)

    def fresh(q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        net._activation_memo.entry = None
        return net(q, qdot)

    first = fresh(q, qdot)
    assert net._activation_memo.entry is not None
    assert torch.equal(net(q.clone(), 2.0 * qdot), fresh(q, 2.0 * qdot))  # same state, another q̇: reused
    moved = q.clone()
    moved[3, 0] += 1e-3
    out = net(moved, qdot)
    assert torch.equal(out, fresh(moved, qdot)) and not torch.equal(out[3], first[3])
    net(q, qdot)
    net.centres.add_(0.01)  # the centres changed in place: the kept φ̄ no longer holds
    assert torch.equal(net(q, qdot), fresh(q, qdot)) and not torch.equal(fresh(q, qdot), first)


@pytest.mark.parametrize("case", ["first", "retried", "all_fail"])
def test_rbf_solve_compiled_makes_the_eager_choices(case):
    """The RLS solve under torch.compile (``torch.cond`` instead of the eager loop's host reads) picks the
    same ridge: the first factorisation, a later one after the first failed (gram − 0.05 on a diagonal
    entry, ridge 0.01: the second ridge, 0.1, factorises), or none (a NaN statistic: the weights stay)."""
    torch._dynamo.reset()
    runs = {}
    for mode in ("eager", "compiled"):
        net = RBFInverse(2, 1, [0.0, 0.0], [1.0, 1.0], units=4, ridge=1e-2)
        gen = torch.Generator().manual_seed(0)
        feats = torch.rand(40, net.features, generator=gen, dtype=torch.float64)
        with torch.no_grad():
            net.gram.copy_(feats.T @ feats)
            net.moment.copy_(feats.T @ torch.rand(40, 1, generator=gen, dtype=torch.float64))
            net.weight.fill_(0.25)
            if case == "retried":
                net.gram.copy_(torch.diag(torch.full((net.features,), -0.05, dtype=torch.float64)) + 1e-3 * net.gram)
            if case == "all_fail":
                net.gram[0, 0] = math.nan
        solve = net._solve if mode == "eager" else torch.compile(net._solve, dynamic=False, fullgraph=True)
        solve()
        runs[mode] = net.weight.clone()
    eye = torch.eye(runs["eager"].shape[1], dtype=torch.float64)
    if case == "all_fail":
        assert torch.equal(runs["eager"], torch.full_like(runs["eager"], 0.25))
    else:  # the first ridge whose factorisation succeeds: 0.01, or 0.1 where 0.01 fails
        ridge = 1e-2 if case == "first" else 1e-1
        assert (int(torch.linalg.cholesky_ex(net.gram + 1e-2 * eye)[1]) == 0) == (case == "first")
        expected = torch.linalg.solve(net.gram + ridge * eye, net.moment).T
        torch.testing.assert_close(runs["eager"], expected, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(runs["compiled"], runs["eager"], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("update", ["rls", "lms"])
def test_rbf_affine_update_equals_the_feature_matrix_formulas(update):
    """The affine RBF's output and update work from φ̄ and z without the (B, N·p) features Φ = φ̄ ⊗ z; they
    equal the formulas over Φ to rounding: u = Φ Wᵀ, ΦᵀΦ and ΦᵀU (RLS), W + lr·mean_b e_b Φ_bᵀ/‖Φ_b‖² (NLMS)."""
    net = RBFInverse(2, 2, [0.0, 0.0], [1.0, 1.0], update=update, qdot_scale=0.05, lr=0.5)
    gen = torch.Generator().manual_seed(3)
    q = torch.rand(300, 2, generator=gen, dtype=F64)
    qdot = 0.05 * torch.randn(300, 2, generator=gen, dtype=F64)
    u = torch.randn(300, 2, generator=gen, dtype=F64)
    with torch.no_grad():
        net.weight.copy_(torch.randn(net.weight.shape, generator=gen, dtype=F64))
    w0 = net.weight.clone()
    phi, _ = net._features(q, qdot)  # (B, N·p), the reference features
    torch.testing.assert_close(net(q, qdot), phi @ w0.T, rtol=0, atol=1e-13)
    net.update(q, qdot, u)
    if update == "rls":
        torch.testing.assert_close(net.gram, phi.T @ phi, rtol=0, atol=1e-12)
        torch.testing.assert_close(net.moment, phi.T @ u, rtol=0, atol=1e-12)
        eye = torch.eye(net.features, dtype=F64)
        torch.testing.assert_close(net.weight, torch.linalg.solve(phi.T @ phi + 1e-2 * eye, phi.T @ u).T)
    else:
        err = u - phi @ w0.T
        step = (err / phi.pow(2).sum(-1, keepdim=True)).T @ phi * (0.5 / q.shape[0])
        torch.testing.assert_close(net.weight - w0, step, rtol=1e-9, atol=1e-13)
