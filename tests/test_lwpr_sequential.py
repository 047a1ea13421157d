"""LWPR's sequential update (``update="sequential"``, ``sdsnet.models.lwpr_sequential``): the C kernel against the
torch code of the same algorithm, the reference library's accuracy on its own test, and what sequential means.

The contract tests (save/restore, masks, the guard, ...) run it as the ``lwpr_sequential`` variant of
tests/test_networks.py.
"""

from __future__ import annotations

import math

import pytest
import torch

from sdsnet import lwprbench
from sdsnet.models import lwpr_native
from sdsnet.models.lwpr import LWPRInverse
from sdsnet.models.lwpr_sequential import SEQUENTIAL

F64 = torch.float64
needs_native = pytest.mark.skipif(lwpr_native.library() is None, reason="no C compiler: the torch code runs")


def _cross(batch: int = 20_000, **kwargs) -> tuple[LWPRInverse, dict]:
    """The reference's cross-function problem, its settings mapped to sdsnet's input (lwprbench)."""
    p = lwprbench.problem_cross(0)
    kw = {**lwprbench.sdsnet_kwargs(p, "sequential"), **kwargs}
    net = LWPRInverse(1, 1, p["low"], p["high"], input="generic", qdot_scale=p["qdot_scale"],
                      max_units=200, **kw)  # fmt: skip
    return net, p


def _learn(net: LWPRInverse, p: dict, batch: int, pairs: int | None = None) -> list[dict]:
    x, y = torch.from_numpy(p["x"]), torch.from_numpy(p["y"])
    end = x.shape[0] if pairs is None else pairs
    return [net.learn(x[i : min(i + batch, end), :1], x[i : min(i + batch, end), 1:], y[i : min(i + batch, end)])
            for i in range(0, end, batch)]  # fmt: skip


@needs_native
def test_the_cross_function_as_accurate_as_the_reference_library():
    """Oracle: the reference C library (ipab-slmc/lwpr) on the same 20,000 pairs, one at a time, measured by
    ``python -m sdsnet.lwprbench``: nMSE 0.02018 with 60 fields. The same algorithm must land there (±2 %, ±3
    fields); sdsnet's batch step with the same settings fails here (nMSE 1.004)."""
    net, p = _cross()
    _learn(net, p, 1024)
    xt = torch.from_numpy(p["xt"])
    with torch.no_grad():
        nmse = lwprbench.nmse(net(xt[:, :1], xt[:, 1:]).numpy(), p["yt"])
    assert nmse == pytest.approx(0.02018, rel=0.02)
    assert abs(net.num_units() - 60) <= 3


def _random_pairs(gen: torch.Generator, batch: int, n: int, m: int) -> tuple[torch.Tensor, ...]:
    """Pairs of a smooth map over the unit region, some outside it (not learnt)."""
    q = 1.2 * torch.rand(batch, n, generator=gen, dtype=F64) - 0.1
    qdot = 0.8 * (2 * torch.rand(batch, n, generator=gen, dtype=F64) - 1)
    u = torch.stack([torch.sin(3 * q[:, 0]) + qdot.sum(-1) * (1 + q[:, -1]), torch.cos(2 * q.sum(-1)) * qdot[:, 0]], -1)
    return q, qdot, u[:, :m] + 0.01 * torch.randn(batch, m, generator=gen, dtype=F64)


@needs_native
@pytest.mark.parametrize(
    "kwargs",
    [
        {"input": "generic"},
        {"input": "affine", "local": "bilinear", "diag_only": False, "w_prune": 0.7},
        {"input": "affine", "local": "linear", "max_units": 6},  # fills up: creation refused
    ],
    ids=["generic-diag", "affine-bilinear-full-prune", "affine-linear-full-slots"],
)
def test_the_kernel_is_the_torch_code(monkeypatch, kwargs):
    """The C kernel and the torch code of lwpr_sequential run the same algorithm: after 300 pairs (with a mask and
    pairs outside the region) every buffer, the field count and the reported statistics agree to 1e-9."""
    settings = {"init_D": 30.0, "w_gen": 0.3, "init_alpha": 50.0, "init_lambda": 0.99, "tau_lambda": 0.99,
                "add_threshold": 0.7, "update": "sequential", **kwargs}  # fmt: skip
    nets, stats = [], []
    for enabled in (True, False):
        monkeypatch.setattr(lwpr_native, "ENABLED", enabled)
        net = LWPRInverse(2, 2, [0.0, 0.0], [1.0, 1.0], qdot_scale=0.8, **settings)
        gen = torch.Generator().manual_seed(3)
        out = []
        for call in range(30):
            q, qdot, u = _random_pairs(gen, 10, 2, 2)
            mask = torch.rand(10, generator=gen) > 0.2 if call % 3 == 0 else None
            out.append(net.learn(q, qdot, u, mask))
        nets.append(net)
        stats.append(out)
    native, torch_code = nets
    assert native.num_units() == torch_code.num_units() > 3
    for key, value in native.state_dict().items():
        if value.is_floating_point():
            assert torch.allclose(value, torch_code.state_dict()[key], rtol=1e-9, atol=1e-12), key
        else:
            assert torch.equal(value, torch_code.state_dict()[key]), key
    for a, b in zip(*stats):
        for key in ("loss", "outside", "units"):
            assert float(a[key]) == pytest.approx(float(b[key]), rel=1e-9, abs=1e-12), key


@needs_native
def test_batches_are_split_into_pairs():
    """Sequential: the same pairs in batches of 1, 7 or 500 leave the same model (bit for bit)."""
    states = []
    for batch in (1, 7, 500):
        net, p = _cross()
        _learn(net, p, batch, pairs=500)
        states.append(net.state_dict())
    for other in states[1:]:
        for key, value in states[0].items():
            assert torch.equal(value, other[key]), key


@needs_native
def test_the_loss_is_each_pairs_error_before_it():
    """One pair per call: the reported loss is forward's squared error just before the call."""
    net, p = _cross()
    _learn(net, p, 256, pairs=2000)
    x, y = torch.from_numpy(p["x"]), torch.from_numpy(p["y"])
    for i in range(2000, 2050):
        with torch.no_grad():
            expected = float((net(x[i : i + 1, :1], x[i : i + 1, 1:]) - y[i : i + 1]).pow(2).mean())
        loss = float(net.learn(x[i : i + 1, :1], x[i : i + 1, 1:], y[i : i + 1])["loss"])
        assert loss == pytest.approx(expected, rel=1e-10, abs=1e-15)


def test_untrusted_fields_do_not_predict():
    """A field predicts once its pair count n_0 exceeds 2·dim x_r; where no trusted field weighs a point the
    nearest field answers (forward never returns 0/0)."""
    net = LWPRInverse(1, 1, [0.0], [1.0], input="generic", update="sequential", init_D=50.0, w_gen=0.2)
    q, qdot = torch.tensor([[0.5]], dtype=F64), torch.zeros(1, 1, dtype=F64)
    net.learn(q, qdot, torch.tensor([[2.0]], dtype=F64))  # creates a field with β0 = 2
    assert net.num_units() == 1 and not bool(net._trusted(1)[0])
    assert float(net(q, qdot)) == pytest.approx(2.0)  # the only field: it answers
    for _ in range(6):
        net.learn(q, qdot, torch.tensor([[2.0]], dtype=F64))
    assert bool(net._trusted(1)[0])


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match=r"network\.update.*'batch', 'sequential'"):
        LWPRInverse(1, 1, [0.0], [1.0], update="pairwise")
    with pytest.raises(ValueError, match=r"network\.metric_rule.*update=sequential"):
        LWPRInverse(1, 1, [0.0], [1.0], update="sequential", metric_rule="running")


def test_the_sequential_buffers_round_trip(tmp_path):
    net, p = _cross()
    _learn(net, p, 64, pairs=300)
    path = tmp_path / "lwpr.pt"
    torch.save(net.state_dict(), path)
    twin, _ = _cross()
    twin.load_state_dict(torch.load(path, weights_only=True))
    assert twin.num_units() == net.num_units()
    for name in SEQUENTIAL:
        assert torch.equal(getattr(twin, name), getattr(net, name)), name
    xt = torch.from_numpy(p["xt"][:50])
    with torch.no_grad():
        assert torch.equal(twin(xt[:, :1], xt[:, 1:]), net(xt[:, :1], xt[:, 1:]))
    assert math.isfinite(float(net.learn(xt[:, :1], xt[:, 1:], torch.zeros(50, 1, dtype=F64))["loss"]))
