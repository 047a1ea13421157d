"""The PDA (Position-and-Direction-to-Action) map: a learnt graph over the state space (SPEC §3).

Four layers (SPEC §3.1), one module each, wired by ``PDAMap`` (``map``):

* **GDL** (``gdl``) — ``N`` nodes with prototypes ``w_i`` over ``q`` (stored in region-normalised
  coordinates ``[0, 1]ⁿ``), self-organised from visited states by neural gas or growing neural gas
  (SPEC §4.3);
* **GCs** (``graph``) — the geometrical connections, learnt by competitive Hebbian learning (winner
  and runner-up are connected, the winner's edges age, old edges die): the symmetric ``adjacency``,
  with the inhibition and blocking that take edges out of the diffusion;
* **INL** — one interneuron per directed edge ``i→j``: the diffusion current ``g_ij [a_i − a_j]₊``
  under a diffusion field ``a`` (``planner``), or during learning the projection of a response onto
  ``w_j − w_i`` (``hebbian``);
* **CL** (``hebbian``) — the control connections ``W_ij ∈ Rᵐ`` (running means of the actions whose
  responses went along ``i→j``, with the responses ``Ξ_ij`` beside them).

Two read-outs: ``forward(q, q̇)`` blends local affine inverses ``u = P_i q̇ + s_i`` (``readout``, for
SDS); ``diffusion_field`` + ``plan_action`` is the planner of SPEC §3.4–§3.5 (``planner``).
"""

from sdsnet.geometry import segments_meet_boxes
from sdsnet.models.pda.gdl import GDL_KINDS, GNGSettings, NeuralGasSchedule
from sdsnet.models.pda.hebbian import Connections, running_mean
from sdsnet.models.pda.map import NODE_BUFFERS, PDAMap
from sdsnet.models.pda.planner import FIELD_METHODS, PLAN_MODES
from sdsnet.models.pda.readout import FITS, READOUTS, LocalFit

__all__ = [
    "PDAMap",
    "GDL_KINDS",
    "FIELD_METHODS",
    "PLAN_MODES",
    "READOUTS",
    "FITS",
    "NODE_BUFFERS",
    "GNGSettings",
    "NeuralGasSchedule",
    "LocalFit",
    "Connections",
    "running_mean",
    "segments_meet_boxes",
]
