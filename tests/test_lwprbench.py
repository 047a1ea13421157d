"""``sdsnet.lwprbench``: LWPR against its reference C library. The reference is not shipped (nor downloaded
here), so its build and driver are tested on a stand-in library with the reference's API whose model predicts
the running mean of the targets (its nMSE has a closed form); the problems, the nMSE and the mapping of the
reference's hyper-parameters are checked against numbers worked out by hand."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from sdsnet import lwprbench

STAND_IN_H = r"""
typedef struct { int numRFS; } LWPR_SubModel;
typedef struct { int nIn, nOut; double w_gen; double *norm_in; LWPR_SubModel *sub; double *mean; long n; } LWPR_Model;
int lwpr_init_model(LWPR_Model *model, int nIn, int nOut, const char *name);
void lwpr_free_model(LWPR_Model *model);
int lwpr_set_init_alpha(LWPR_Model *model, double alpha);
int lwpr_set_init_D_spherical(LWPR_Model *model, double sigma);
int lwpr_update(LWPR_Model *model, const double *x, const double *y, double *yp, double *max_w);
void lwpr_predict(const LWPR_Model *model, const double *x, double cutoff, double *y, double *conf, double *max_w);
"""
STAND_IN_C = r"""
#include <stdlib.h>
#include <lwpr.h>
int lwpr_init_model(LWPR_Model *m, int nIn, int nOut, const char *name) {
    int i;
    m->nIn = nIn; m->nOut = nOut; m->n = 0;
    m->norm_in = calloc(nIn, sizeof(double)); m->mean = calloc(nOut, sizeof(double));
    m->sub = calloc(nOut, sizeof(LWPR_SubModel));
    for (i = 0; i < nOut; i++) m->sub[i].numRFS = 1;
    return 1;
}
void lwpr_free_model(LWPR_Model *m) { free(m->norm_in); free(m->mean); free(m->sub); }
int lwpr_set_init_alpha(LWPR_Model *m, double a) { return 1; }
int lwpr_set_init_D_spherical(LWPR_Model *m, double d) { return 1; }
int lwpr_update(LWPR_Model *m, const double *x, const double *y, double *yp, double *w) {
    int j;
    m->n++;
    for (j = 0; j < m->nOut; j++) m->mean[j] += (y[j] - m->mean[j]) / m->n;
    return 1;
}
void lwpr_predict(const LWPR_Model *m, const double *x, double c, double *y, double *conf, double *w) {
    int j;
    for (j = 0; j < m->nOut; j++) y[j] = m->mean[j];
}
"""


@pytest.fixture(scope="module")
def stand_in(tmp_path_factory):
    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    root = tmp_path_factory.mktemp("lwpr")
    (root / "include").mkdir()
    (root / "src").mkdir()
    (root / "include" / "lwpr.h").write_text(STAND_IN_H)
    (root / "src" / "lwpr.c").write_text(STAND_IN_C)
    for name in lwprbench.SOURCES[1:]:
        (root / "src" / name).write_text("")
    return root


def test_the_driver_trains_and_predicts_through_the_reference_api(stand_in):
    """The driver's loop feeds every pair to lwpr_update and predicts every test point: on the stand-in (the
    running mean) the nMSE is that of the training targets' mean, ``(var + (mean − ȳ_test)²)/var``."""
    p = lwprbench.problem_cross(0)
    row = lwprbench.run_reference(lwprbench.build_reference(stand_in), p)
    mean, yt = p["y"].mean(0), p["yt"]
    assert row["nmse"] == pytest.approx(float(np.mean(((yt - mean) ** 2).mean(0) / yt.var(0))), rel=1e-9)
    assert row["units"] == 1 and row["pairs_per_s"] > 0


def test_a_path_that_is_not_the_library_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"not a checkout of the library \(no src/lwpr.c\); get it with: git clone"):
        lwprbench.build_reference(tmp_path)
    (tmp_path / "src").mkdir()
    (tmp_path / "include").mkdir()
    (tmp_path / "include" / "lwpr.h").write_text("")
    for name in lwprbench.SOURCES:
        (tmp_path / "src" / name).write_text("this is not C")
    if shutil.which("cc") is not None:
        with pytest.raises(ValueError, match="cc could not build it") as info:
            lwprbench.build_reference(tmp_path)
        assert "\n" not in str(info.value)


def test_the_cross_problem_is_the_papers():
    p = lwprbench.problem_cross(0)
    assert p["x"].shape == (20_000, 2) and p["xt"].shape == (41 * 41, 2)
    # the function at hand-picked points: max{e^-10x1², e^-50x2², 1.25 e^-5(x1²+x2²)}
    x = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 1.0], [1.0, 1.0]])
    want = [1.25, 1.0, 1.0, 1.25 * np.exp(-10)]  # (0.5, 0) and (0, 1): the ridge of one term at 1
    assert lwprbench.cross(x)[:, 0] == pytest.approx(want, rel=1e-12)
    assert np.std(p["y"] - lwprbench.cross(p["x"])) == pytest.approx(0.1, rel=0.03)  # the noise, σ = 0.1


def test_the_reference_hyper_parameters_map_to_the_normalised_input():
    """Inputs halved (ρ = ½): D = 50 → 200, α = 250 → 1000, penalty 1e-6 → 6.25e-8; only D and w_gen otherwise."""
    p = lwprbench.problem_cross(0)
    mapped = lwprbench.sdsnet_kwargs(p, "mapped")
    assert mapped["init_D"] == 200.0 and mapped["init_alpha"] == 1000.0 and mapped["w_gen"] == 0.2
    assert mapped["penalty"] == pytest.approx(6.25e-8) and mapped["init_lambda"] == 0.999
    assert lwprbench.sdsnet_kwargs(p, "defaults") == {"init_D": 200.0, "w_gen": 0.2}
    assert lwprbench.sdsnet_kwargs(p, "sequential") == {**mapped, "update": "sequential"}
    assert lwprbench.sdsnet_kwargs(p, "running") == {**mapped, "metric_rule": "running"}


def test_sdsnet_learns_the_cross_function_in_batches():
    """Batch 1024 over the 20,000 pairs (a few seconds): well below the mean predictor's nMSE of about 1."""
    row = lwprbench.run_sdsnet(lwprbench.problem_cross(0), 1024, "defaults")
    assert row["pairs"] == 20_000 and 0 < row["nmse"] < 0.2 and row["units"] > 10 and row["pairs_per_s"] > 0


def test_nmse_is_the_mse_over_the_targets_variance():
    target = np.array([[0.0, 0.0], [2.0, 4.0]])
    assert lwprbench.nmse(np.array([[1.0, 2.0], [1.0, 2.0]]), target) == pytest.approx(1.0)
    assert lwprbench.nmse(target, target) == 0.0
