"""The online Jacobian estimators (eqs. 2 and 6) on MuJoCo physics, measured.

The demo scene is driven open loop along the benchmark's scripted drives (the tube
wraps the L-shaped object and drags it: DEMO_DRIVE, then WEAVE_DRIVE with the robots
turning relative to each other and SHEAR_DRIVE with them at different speeds), seed 0,
recorded once per module. The estimators are replayed causally on the recordings, as
``tubeherd bench estimation`` does.

Measured on these recordings (mm; the scenario's least squares, window 10, ridge
1e-4 m^2; ``tubeherd bench estimation`` pools 5 seeds):

=========================== ============ ============== ===================
figure                      default lsq  prior only     bound asserted
=========================== ============ ============== ===================
marker 1-step median, demo  0.18         0.11           <= 1
marker 1-step median, all   0.67         0.65           <= 1
marker 1-step p95, all      2.18         5.43           prior / lsq >= 2
marker 1-step median, shear 1.06         2.58           prior / lsq >= 2
tube sum 4-step within 60   100 %        100 %          >= 90 %
tube sum 4-step p95         30.3         53.0           prior / lsq >= 1.4
object 1-step norm p95      2.5          3.4            all within 30
object 4-step within 30     100 %        100 %          >= 95 %
=========================== ============ ============== ===================

The prior alone is exact for rigid translations, which make up most of the demo
drive, so the learned J does not beat it in the pooled median; it does beat it
where the tube deforms (the quarter turn, the shear drive) and in the tails. A
weaker ridge (1e-6) predicts one step 3x better here but plans worse in the closed
loop, where J is used 30 steps ahead. The largest 4-step errors are windows that
span a change of leg, where the new direction of dpsi was never in the window.
"""

from __future__ import annotations

import numpy as np
import pytest

from tubeherd.bench.estimation import (
    SCHEDULES,
    EstimatorSpec,
    dragged_steps,
    estimator_specs,
    evaluate,
    merge,
    record,
    summarise,
)
from tubeherd.scenario import load_scenario

from .conftest import SCENARIOS

MM = 1e-3


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIOS / "demo.yaml")


@pytest.fixture(scope="module")
def recordings(scenario):
    """Seed 0 of every scripted drive, observed every control period (about 2 s)."""
    return {name: record(scenario, legs, 0, name) for name, legs in SCHEDULES.items()}


@pytest.fixture(scope="module")
def figures(scenario, recordings):
    """summarise() of the default estimator and the prior-only baseline, per drive and
    pooled over the drives."""
    default, _ = estimator_specs(scenario)
    out = {}
    for label, spec in (("default", default), ("prior", EstimatorSpec("prior"))):
        N_s = scenario.controller.control_steps
        per = {name: evaluate(rec, spec, N_s) for name, rec in recordings.items()}
        out[label] = {name: summarise(e) for name, e in per.items()}
        out[label]["all"] = summarise(merge(list(per.values())))
    return out


def test_the_default_is_the_scenarios_least_squares(scenario):
    default, variants = estimator_specs(scenario)
    assert (default.kind, default.kw) == ("lsq", {"window": 10, "ridge": 1e-4})
    assert {"lsq_w5", "lsq_w10", "lsq_w20", "lsq_w40", "broyden", "prior_only"} <= set(variants)


def test_the_drives_drag_the_object_and_move_the_markers(recordings):
    """The object figures are not vacuous: the object is dragged for most of each drive
    (73-80 of 100-106 steps) and the markers move about 15 mm a step."""
    for name, rec in recordings.items():
        assert dragged_steps(rec.p_t, 5e-4).sum() >= 60, name
        step = np.linalg.norm(np.diff(rec.q, axis=0), axis=2)
        assert 10 * MM < np.median(step) < 20 * MM, name


def test_one_step_marker_error_median_is_within_1_mm(figures):
    d = figures["default"]
    assert d["demo"]["marker_one_step_error_m"]["median"] <= 1 * MM  # measured 0.18 mm
    assert d["all"]["marker_one_step_error_m"]["median"] <= 1 * MM  # measured 0.67 mm


def test_learning_beats_the_prior_where_the_tube_deforms(figures):
    """Measured factors: 2.5 on the pooled p95, 2.4 on the shear drive's median."""
    d, p = figures["default"], figures["prior"]
    key = "marker_one_step_error_m"
    assert p["all"][key]["p95"] >= 2.0 * d["all"][key]["p95"]
    assert p["shear"][key]["median"] >= 2.0 * d["shear"][key]["median"]


def test_four_step_tube_sum_error_is_mostly_within_6_cm(figures):
    """The paper's Fig. 8g bound. Both estimators meet it in every window here (p95
    31 mm learned, 53 mm prior); the largest errors are windows that span a change
    of leg, where the new direction of dpsi was never excited."""
    d, p = figures["default"]["all"], figures["prior"]["all"]
    key = "tube_sum_ns_step_error_m"
    assert d[key]["fraction_within"] >= 0.90  # measured 1.00
    assert p[key]["p95"] >= 1.4 * d[key]["p95"]  # measured 1.7


def test_object_prediction_error_is_within_3_cm_while_dragged(figures):
    """The paper's Fig. 8h bound on p_t^p - p_t (eq. 6), per component and as a norm."""
    d = figures["default"]["all"]
    one, four = d["object_one_step_error_m"], d["object_ns_step_error_m"]
    assert one["norm"]["n"] >= 150 and four["norm"]["n"] >= 150
    assert one["norm"]["fraction_within"] == 1.0
    assert one["norm"]["p95"] <= 4e-3  # measured 2.5 mm (the paper's bound is 30 mm)
    for c in "xy":
        assert one[c]["fraction_within"] == 1.0
        assert four[c]["fraction_within"] >= 0.95
    assert four["norm"]["fraction_within"] >= 0.95  # measured 1.00 (0.994 over 5 seeds)
