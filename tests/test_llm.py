"""The LLM's fast paths give the numbers of the plain rules bit for bit.

``LLMInverse`` learns on node-major ``(N, p, b)`` regressors in working memory, keeps the last winners,
and builds the lattice neighbourhood from the distinct lattice distances; ``_local_reference`` is the
step written as the rules read (sample-major). These tests hold the two to the same bits, so that a
change of torch's reduction order or of the BLAS path shows here rather than in the README's numbers.
The shared contract is in tests/test_networks.py.
"""

from __future__ import annotations

import pytest
import torch

from sdsnet.models.llm import LLMInverse

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")  # the bit-for-bit checks hold the 1-thread BLAS path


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
    fast = LLMInverse(n, m, [0.0] * n, [1.0] * n, **kwargs)
    plain = LLMInverse(n, m, [0.0] * n, [1.0] * n, **kwargs)
    assert fast._node_major()
    plain._node_major = lambda: False  # the sample-major rules
    gen = torch.Generator().manual_seed(0)
    for step in range(40):
        q, qdot, u, mask = _batch(gen, 1 + (step * 37) % 300, n, m)
        a, b = fast.update_tensors(q, qdot, u, mask), plain.update_tensors(q, qdot, u, mask)
        assert all(torch.equal(torch.as_tensor(a[k]), torch.as_tensor(b[k])) for k in a), step
        with torch.no_grad():
            assert torch.equal(fast(q, qdot), plain(q, qdot))
    for key, value in plain.state_dict().items():
        assert torch.equal(fast.state_dict()[key], value), key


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
