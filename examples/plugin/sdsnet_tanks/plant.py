"""Two coupled tanks filled by two pumps: a control-affine plant of sdsnet's (``ControlAffinePlant``).

Levels ``h = (h1, h2)`` (m), pump flows ``u = (u1, u2)`` (m³/s) into tank 1 and tank 2; each tank
drains through its own outlet (Torricelli) and the two exchange water through a connecting pipe::

    S ḣ1 = k1 u1 − c1 √h1 − c12 s(h1 − h2)
    S ḣ2 = k2 u2 − c2 √h2 + c12 s(h1 − h2),        s(x) = sign(x) √|x|

so ``b(h) = (−c1 √h1 − c12 s(h1 − h2), −c2 √h2 + c12 s(h1 − h2)) / S`` and ``A = diag(k1, k2) / S``
(constant, invertible: the plant is strongly controllable, n = m = 2). ``k1``, ``k2`` are the pumps'
efficiencies: a worn pump (``k < 1``) delivers less than commanded, which a model of the new pump
does not know — the perturbation SDS is made for (D = A_true A_model⁻¹ = diag(k) is positive
definite, so the model error is sign-proper).
"""

from __future__ import annotations

import torch
from torch import Tensor

from sdsnet.plants.base import ControlAffinePlant


def signed_sqrt(x: Tensor) -> Tensor:
    """``sign(x) √|x|`` (the flow through a pipe with head difference ``x``)."""
    return torch.sign(x) * torch.sqrt(torch.abs(x))


class TwoTanks(ControlAffinePlant):
    """Two coupled tanks (module docstring); batched over B, every parameter may be per element."""

    state_names = ("h1", "h2")
    control_names = ("u1", "u2")
    defaults = {"area": 1.0, "k1": 1.0, "k2": 1.0, "c1": 0.5, "c2": 0.4, "c12": 0.3}
    param_ranges = {name: (0.0, float("inf")) for name in defaults}
    domain_low = (0.0, 0.0)  # the levels stay positive (an empty tank has no √h)
    domain_high = (2.0, 2.0)  # the tanks' height (m)

    def b(self, q: Tensor) -> Tensor:
        """``(B, 2)`` drift: the outflows and the exchange between the tanks, over the area."""
        h1, h2 = q[:, :1].clamp_min(0.0), q[:, 1:].clamp_min(0.0)  # (B, 1) columns, as the parameters
        exchange = self.scalar("c12") * signed_sqrt(h1 - h2)
        out1 = -self.scalar("c1") * torch.sqrt(h1) - exchange
        out2 = -self.scalar("c2") * torch.sqrt(h2) + exchange
        return torch.cat([out1, out2], dim=1) / self.scalar("area")

    def A(self, q: Tensor) -> Tensor:
        """``(B, 2, 2)`` input matrix ``diag(k1, k2) / S``."""
        k1, k2 = torch.broadcast_tensors(self.scalar("k1"), self.scalar("k2"))  # each batched or shared
        gains = torch.cat([k1, k2], dim=1) / self.scalar("area")  # (B or 1, 2)
        return torch.diag_embed(gains).expand(q.shape[0], 2, 2)
