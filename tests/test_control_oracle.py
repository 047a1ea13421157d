"""python-control as an oracle (extra ``control``): the linear static-controller loop against
python-control's simulation of the same discrete loop, and the bioreactor's linearisation at the
paper's equilibria against ``control.linearize`` and SPEC §1.3's eigenvalues."""

from __future__ import annotations

import numpy as np
import pytest
import torch

control = pytest.importorskip("control")

from sdsnet.control import ProportionalField, StaticController  # noqa: E402
from sdsnet.interop.control import to_iosystem, to_statespace  # noqa: E402
from sdsnet.models import AnalyticInverse  # noqa: E402
from sdsnet.plants import Bioreactor  # noqa: E402
from sdsnet.plants.linear import LinearPlant  # noqa: E402
from sdsnet.sim import Protocol, rollout  # noqa: E402

F64 = torch.float64


def test_linear_plant_is_its_statespace():
    plant = LinearPlant({"B": [[-1.0, 1.0], [0.0, -2.0]], "A": [[1.0, 0.5], [0.0, 2.0]]})
    sys = plant.to_control()
    np.testing.assert_array_equal(sys.A, [[-1.0, 1.0], [0.0, -2.0]])  # python-control's A is the drift B
    np.testing.assert_array_equal(sys.B, [[1.0, 0.5], [0.0, 2.0]])
    np.testing.assert_array_equal(sys.C, np.eye(2))
    np.testing.assert_allclose(np.sort(sys.poles().real), [-2.0, -1.0], atol=1e-12)
    with pytest.raises(TypeError, match="needs a LinearPlant"):
        to_statespace(Bioreactor())
    with pytest.raises(ValueError, match="batched"):
        to_iosystem(Bioreactor().stacked([{"gamma": 0.48}, {"gamma": 0.5}]))


def test_linear_step_static_loop_matches_python_control():
    """linear_step's static controller with the halved-gain model (model A = 2 A, λ = 1) on the true
    plant, zero-order hold every Δt_c = 0.1 s: sdsnet's rollout (RK4, 50 substeps) against python-control's
    simulation of the discretised (ZOH, matrix exponential) loop u_k = K q_k + F q*, K = −Ã⁻¹(λI + B),
    F = λ Ã⁻¹. Tolerance 1e-11 on the states (measured 8e-14: RK4 at h = 2 ms against the matrix exponential)."""
    lam, dtc, steps = 1.0, 0.1, 100
    plant = LinearPlant()
    model = AnalyticInverse(plant.with_params(A=2.0 * plant.params["A"]))
    controller = StaticController(model, ProportionalField(field_gain=lam), control_dt=dtc)
    q0 = torch.tensor([[0.0, 0.0]], dtype=F64)
    q_star = torch.tensor([0.5, -0.3], dtype=F64)
    protocol = Protocol(
        q0=q0, setpoints=q_star.view(1, 1, 2), phase_s=steps * dtc, dt=dtc / 50, control_dt=dtc, integrator="rk4"
    )
    result = rollout(plant, controller, protocol, record=True)
    ours = result.q[:, 0].numpy()  # (K + 1, n) at the control instants

    sys_d = control.c2d(to_statespace(plant), dtc, method="zoh")
    b_mat, a_model = plant.params["B"].numpy(), 2.0 * plant.params["A"].numpy()
    k_gain = -np.linalg.solve(a_model, lam * np.eye(2) + b_mat)
    f_gain = lam * np.linalg.inv(a_model)
    controller_sys = control.ss([], [], [], np.hstack((k_gain, f_gain)), dt=dtc)  # u = [K F] [q; q*]
    plant_sys = control.ss(sys_d.A, sys_d.B, np.eye(2), np.zeros((2, 2)), dt=dtc)
    loop = control.interconnect(
        [
            control.ss(plant_sys, inputs=["u0", "u1"], outputs=["q0", "q1"], states=["x0", "x1"], name="plant"),
            control.ss(controller_sys, inputs=["q0", "q1", "r0", "r1"], outputs=["u0", "u1"], name="controller"),
        ],
        inplist=["r0", "r1"],
        outlist=["q0", "q1"],
    )
    t = np.arange(steps + 1) * dtc
    reference = np.tile(q_star.numpy()[:, None], (1, steps + 1))
    theirs = control.forced_response(loop, T=t, U=reference, X0=q0.numpy()[0]).outputs.T
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-11)
    assert abs(ours[-1] - ours[0]).max() > 0.1  # the loop moved: the comparison is not of two constants


@pytest.mark.parametrize(
    ("q_eq", "u_eq", "eig"),
    [
        ((0.128698, 0.868820), (0.801221, 0.000470), (-0.0267, 1.7579)),  # SPEC §1.3: stable focus
        ((0.173704, 0.797817), (1.065184, 0.000466), (0.1632, 1.6017)),  # unstable focus (limit cycle)
    ],
)
def test_bioreactor_linearisation_matches_control_linearize(q_eq, u_eq, eig):
    """``control.linearize`` of the plant's ``f`` (finite differences in python-control) against the
    Jacobian of the same ``f`` by autograd (to 1e-5) and the eigenvalues SPEC §1.3 quotes (to 5e-4: SPEC
    gives the points to 6 digits, and at them f is 1e-5, not 0; measured deviation 1.2e-4)."""
    plant = Bioreactor()
    sys = to_iosystem(plant)
    lin = control.linearize(sys, np.array(q_eq), np.array(u_eq))
    q = torch.tensor([q_eq], dtype=F64)
    u = torch.tensor([u_eq], dtype=F64)
    jac_q = torch.autograd.functional.jacobian(lambda x: plant.f(x, u)[0], q)[:, 0].numpy()
    jac_u = torch.autograd.functional.jacobian(lambda v: plant.f(q, v)[0], u)[:, 0].numpy()
    np.testing.assert_allclose(lin.A, jac_q, atol=1e-5)
    np.testing.assert_allclose(lin.B, jac_u, atol=1e-5)
    poles = np.linalg.eigvals(lin.A)
    top = poles[np.argmax(poles.imag)]
    assert top.real == pytest.approx(eig[0], abs=5e-4)
    assert top.imag == pytest.approx(eig[1], abs=5e-4)
    # the state is an equilibrium of the plant under u_eq, to SPEC's rounding (measured |f| ≤ 2.6e-5)
    assert float(plant.f(q, u).abs().max()) < 1e-4
