"""The hyper-parameter ranges of ``LWPRInverse`` (``network.<key>``, SPEC §4.6), checked before any work."""

from __future__ import annotations

import math

from sdsnet.models.base import check_hyper as _check


def check_settings(
    dim_r: int,
    max_units: int,
    init_D: float,
    w_gen: float,
    w_prune: float,
    w_cutoff: float,
    init_lambda: float,
    final_lambda: float,
    tau_lambda: float,
    init_S2: float,
    add_threshold: float,
    init_proj: int,
    max_proj: int | None,
    update_D: bool,
    diag_only: bool,
    init_alpha: float,
    penalty: float,
) -> int:
    """``ValueError`` naming ``network.<key>``, the value and the allowed range for any value out of range;
    returns ``max_proj`` (``None``: the regression input's dimension ``dim_r``)."""
    max_proj = dim_r if max_proj is None else max_proj
    _check(isinstance(max_units, int) and max_units >= 1, "max_units", max_units, "an integer >= 1")
    _check(0 < init_D < math.inf, "init_D", init_D, "a finite value > 0")
    _check(0 < w_gen < 1, "w_gen", w_gen, "(0, 1)")
    _check(w_gen < w_prune <= 1, "w_prune", w_prune, f"(w_gen={w_gen}, 1]")
    _check(0 <= w_cutoff < w_gen, "w_cutoff", w_cutoff, f"[0, w_gen={w_gen})")
    for key, value in (("init_lambda", init_lambda), ("final_lambda", final_lambda)):
        _check(0 < value <= 1, key, value, "(0, 1]")
    _check(0 <= tau_lambda < 1, "tau_lambda", tau_lambda, "[0, 1)")
    _check(0 < init_S2 < math.inf, "init_S2", init_S2, "a finite value > 0")
    _check(0 < add_threshold <= 1, "add_threshold", add_threshold, "(0, 1]")
    _check(
        isinstance(max_proj, int) and 1 <= max_proj <= dim_r, "max_proj", max_proj,
        f"an integer in [1, {dim_r}] (the regression input's dimension) or null",
    )  # fmt: skip
    _check(isinstance(init_proj, int) and 1 <= init_proj <= max_proj, "init_proj", init_proj, f"[1, {max_proj}]")
    _check(isinstance(update_D, bool), "update_D", update_D, "true or false")
    _check(isinstance(diag_only, bool), "diag_only", diag_only, "true or false")
    _check(0 <= init_alpha < math.inf, "init_alpha", init_alpha, "a finite value >= 0")
    _check(0 <= penalty < math.inf, "penalty", penalty, "a finite value >= 0")
    return max_proj
