"""The LLM's fast paths give the numbers of the plain rules.

``LLMInverse`` learns on node-major ``(N, p, b)`` regressors in working memory, keeps the last winners,
and builds the lattice neighbourhood from the distinct lattice distances; ``_local_reference`` is the
step written as the rules read (sample-major). The node-major step hands the matrix products other
operands (``bmm`` over ``(N, m, p) x (N, p, b)`` instead of einsum's sample-major contraction), so the
same sums are added in an order that the BLAS chooses: it is the same arithmetic up to rounding, and
which last bits come out depends on the CPU's kernels (the machine the step was written on gave the same
bits; AMD EPYC CPUs under torch 2.13's MKL do not). The two are held to float64 rounding, the counts
(winners' hits, steps) exactly. What really is the same sequence of operations (the lattice table from
the distinct distances, the kept winners) stays bit for bit.
The shared contract is in tests/test_networks.py.
"""

from __future__ import annotations

import pytest
import torch

from sdsnet.models.llm import LLMInverse

F64 = torch.float64


# The node-major and the reference step: float64, the same terms summed in another order by the BLAS, over
# 40 steps of up to 300 pairs. Observed here (AMD EPYC, MKL, 1 and 2 threads): at most 9e-16 absolute on
# entries of order 1 (a few ulps), 4e-12 relative on the smallest outputs (cancellation). atol 1e-12 (~4500
# ulps at 1) and rtol 1e-10 leave room for other CPUs' kernels and for the rounding carried through the
# steps, and stay far below what a different rule would change (a rate, a sign, a term: 1e-3 and more).
STEP_TOL = {"rtol": 1e-10, "atol": 1e-12}


def _assert_same_to_rounding(a, b, msg: str) -> None:
    """Floating tensors equal to ``STEP_TOL``; integer and bool ones (counts, flags) exactly."""
    a, b = torch.as_tensor(a), torch.as_tensor(b)
    if a.is_floating_point():
        torch.testing.assert_close(a, b, **STEP_TOL, msg=msg)
    else:
        assert a.dtype == b.dtype and torch.equal(a, b), msg


def _batch(gen: torch.Generator, batch: int, n: int, m: int) -> tuple[torch.Tensor, ...]:
    q = torch.rand(batch, n, generator=gen, dtype=F64) * 1.2 - 0.1  # some pairs outside the region
    qdot = torch.randn(batch, n, generator=gen, dtype=F64) * 0.05
    u = torch.randn(batch, m, generator=gen, dtype=F64)
    mask = torch.rand(batch, generator=gen) < 0.9
    return q, qdot, u, mask


@pytest.mark.parametrize(
    ("n", "m", "kwargs"),
    [
        (2, 2, {"units": 144}),  # the main job's map
        (2, 3, {"units": 64, "t_max": 20}),
        (2, 2, {"units": 256, "input": "generic", "qdot_scale": 0.2}),
    ],
)
def test_node_major_step_is_the_reference_step(n: int, m: int, kwargs: dict) -> None:
    """Step by step the same statistics, predictions and state as the sample-major rules, to float64
    rounding (``STEP_TOL``); the same winners throughout (the hit counts agree exactly)."""
    fast = LLMInverse(n, m, [0.0] * n, [1.0] * n, **kwargs)
    plain = LLMInverse(n, m, [0.0] * n, [1.0] * n, **kwargs)
    assert fast._node_major()
    plain._node_major = lambda: False  # the sample-major rules
    gen = torch.Generator().manual_seed(0)
    for step in range(40):
        q, qdot, u, mask = _batch(gen, 1 + (step * 37) % 300, n, m)
        a, b = fast.update_tensors(q, qdot, u, mask), plain.update_tensors(q, qdot, u, mask)
        assert a.keys() == b.keys()
        for k in a:
            _assert_same_to_rounding(a[k], b[k], f"step {step}: {k}")
        with torch.no_grad():
            torch.testing.assert_close(fast(q, qdot), plain(q, qdot), **STEP_TOL, msg=f"step {step}: prediction")
        for key, value in plain.state_dict().items():
            _assert_same_to_rounding(fast.state_dict()[key], value, f"step {step}: {key}")
        assert torch.equal(fast.hits, plain.hits), step  # counts (in float64): the same winners, exactly
    assert int(fast.steps) == int(plain.steps) > 0 and float(plain.hits.sum()) > 0


def test_lattice_table_is_exp_of_the_whole_table() -> None:
    net = LLMInverse(2, 2, [0.0, 0.0], [1.0, 1.0], units=144)
    for step in range(0, net.t_max + 1, 7):  # σ from 1 down to 0.1: most entries underflow at the end
        two_sigma2 = net._schedule[step, 3]
        assert torch.equal(net._lattice_table(two_sigma2), torch.exp(-net._lattice_d2 / two_sigma2))


def test_kept_winners_follow_the_prototypes() -> None:
    net = LLMInverse(2, 2, [0.0, 0.0], [1.0, 1.0], units=16)
    gen = torch.Generator().manual_seed(1)
    q, qdot, u, _ = _batch(gen, 50, 2, 2)
    for _ in range(5):
        net.update_tensors(q, qdot, u)
    before = net(q, qdot)  # winners kept for q
    other = LLMInverse(2, 2, [0.0, 0.0], [1.0, 1.0], units=16)
    other.load_state_dict(net.state_dict())
    with torch.no_grad():
        net.prototypes.copy_(net.prototypes.flip(0))  # in place: the kept winners no longer hold
        other.prototypes.copy_(other.prototypes.flip(0))
    assert torch.equal(net(q, qdot), other(q, qdot))
    assert not torch.equal(net(q, qdot), before)


def test_prediction_keeps_its_gradient_in_qdot() -> None:
    """The probe differentiates the prediction with respect to q̇ (sdsnet.analysis.sp)."""
    net = LLMInverse(2, 2, [0.0, 0.0], [1.0, 1.0], units=16)
    gen = torch.Generator().manual_seed(2)
    q, qdot, u, _ = _batch(gen, 20, 2, 2)
    net.update_tensors(q, qdot, u)
    x = qdot.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(net(q, x).sum(), x)
    assert torch.isfinite(grad).all()
