"""Figures in the layout of the seed paper's Fig. 3."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from torch import Tensor  # noqa: E402

from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.models.pda import PDAMap  # noqa: E402
from sdsnet.sim.rollout import RolloutResult  # noqa: E402


def tracking_figure(
    result: RolloutResult,
    names: list[str],
    state_names: tuple[str, ...],
    control_names: tuple[str, ...],
    ideal_u: Tensor,
    title: str = "",
) -> Figure:
    """One column per case: error in % vs time (top), controls and their ideal values vs time (bottom).

    ``ideal_u: (K+1, B, m)`` are the equilibrium controls of the true plant at the current set-point.
    A diverged case is drawn up to its divergence time and marked.
    """
    if result.t is None:
        raise ValueError("tracking_figure needs a rollout recorded with record=True")
    cols = len(names)
    fig, axes = plt.subplots(2, cols, figsize=(4.2 * cols, 6.0), sharex=True, squeeze=False)
    t = result.t.cpu().numpy()
    err = result.error_pct.detach().cpu().numpy()
    u = result.u.detach().cpu().numpy()
    ideal = ideal_u.detach().cpu().numpy()
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, name in enumerate(names):
        ax_e, ax_u = axes[0, i], axes[1, i]
        for j, s in enumerate(state_names):
            ax_e.plot(t, err[:, i, j], color=colors[j % len(colors)], label=f"{s} error")
        ax_e.axhline(0.0, color="0.6", lw=0.8)
        ax_e.set_title(name + ("  (diverged)" if bool(result.diverged[i]) else ""))
        ax_e.set_ylabel("error (%)")
        ax_e.legend(loc="best", fontsize=8)
        for j, s in enumerate(control_names):
            c = colors[(j + 2) % len(colors)]
            ax_u.step(t[:-1], u[:, i, j], where="post", color=c, label=s)
            ax_u.plot(t, ideal[:, i, j], color=c, ls="--", lw=1.0, label=f"{s}* (ideal)")
        ax_u.set_xlabel("time (s)")
        ax_u.set_ylabel("control")
        ax_u.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def network_figure(network: InverseModel, state_names: Sequence[str] = ("q1", "q2")) -> Figure | None:
    """A picture of what ``network`` learnt, or ``None`` for a network that has none.

    A ``PDAMap``: its GDL nodes (coloured by ``log(1 + samples)``) and geometrical connections over
    the first two state coordinates.
    """
    if not isinstance(network, PDAMap):
        return None
    w = network.nodes_q().detach().cpu().numpy()
    count = network.node_count.detach().cpu().numpy()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    i, j = np.nonzero(np.triu(network.adjacency.detach().cpu().numpy()))
    for a, b in zip(i, j):
        ax.plot(w[[a, b], 0], w[[a, b], 1 if network.n > 1 else 0], color="0.7", lw=0.7)
    sc = ax.scatter(w[:, 0], w[:, 1 if network.n > 1 else 0], c=np.log1p(count), s=14, cmap="viridis", zorder=3)
    fig.colorbar(sc, ax=ax, label="log(1 + samples)")
    ax.set_xlabel(state_names[0])
    ax.set_ylabel(state_names[1] if len(state_names) > 1 else "")
    ax.set_title(f"PDA map: {network.num_nodes} GDL nodes, {network.num_edges()} GCs")
    fig.tight_layout()
    return fig
