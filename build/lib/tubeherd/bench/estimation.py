"""``tubeherd bench estimation``: prediction errors of the online Jacobian estimators.

The robots follow scripted drives in the MuJoCo world of the demo scenario: the
tube wraps the L-shaped object and drags it. Every control period (0.15 s) is
recorded once; then every estimator is replayed on the same recordings, fed
causally as the controller feeds it (update with the sample k-1 -> k, then
predict k -> k+1), and scored on

- the one-step error of each marker, ||q_j(k) + (J dpsi)_j - q_j(k+1)|| (eq. 2);
- the N_s-step error of the tube, sum_j ||q_j^p(k+N_s) - q_j(k+N_s)|| with J frozen
  at k and the robots' actual motion, q^p(k+N_s) = q(k) + J (psi(k+N_s) - psi(k)),
  the quantity of the paper's Fig. 8g ("mostly within 6 cm");
- the error of the object's position p_t^p - p_t (eq. 6; p_t the centre of the
  minimum enclosing circle of the object's outline), one-step and N_s-step, while
  the object is being dragged (the paper's Fig. 8h, "within +-3 cm").

The baseline, measured in the same run on the same recordings, is the prior alone
(:func:`~tubeherd.model.estimation.marker_prior`, :func:`~tubeherd.model.estimation.object_prior`,
no learning). ``--seconds`` does not apply: the drives fix their durations.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from tubeherd.model.estimation import make_estimator, marker_prior, object_prior
from tubeherd.model.geometry import minimum_enclosing_circle
from tubeherd.plants.sim.drive import DEMO_DRIVE, drive_duration, scripted_command
from tubeherd.scenario import Scenario, load_scenario

Legs = Sequence[tuple[float, Sequence[float]]]

# The first two legs of DEMO_DRIVE (enter the object into the tube's U, a quarter turn
# left about robot 2) end with the pair facing -x, robot 1 north of robot 2, the object
# in the U behind them; the drives below then drag it differently.
_ENTER_AND_TURN = DEMO_DRIVE[:2]
_STOP = ((1.0, (0.0, 0.0, 0.0, 0.0)),)

WEAVE_DRIVE: tuple[tuple[float, tuple[float, float, float, float]], ...] = (
    *_ENTER_AND_TURN,
    # Drag while the robots turn relative to each other: towards each other, apart,
    # then back to parallel. Their distance swings between about 0.16 and 0.20 m and
    # the tube's U is squeezed and opened around the object.
    (1.5, (0.10, 0.10, 0.10, -0.10)),
    (3.0, (0.10, -0.10, 0.10, 0.10)),
    (1.5, (0.10, 0.10, 0.10, -0.10)),
    *_STOP,
)

SHEAR_DRIVE: tuple[tuple[float, tuple[float, float, float, float]], ...] = (
    *_ENTER_AND_TURN,
    # Drag with the robots at different speeds and fixed headings: the pair's chord
    # turns against the direction of travel (robot 1 ahead, then robot 2 ahead, then
    # level again) and the distance grows from 0.20 to about 0.22 m and back.
    (1.5, (0.12, 0.0, 0.06, 0.0)),
    (3.0, (0.06, 0.0, 0.12, 0.0)),
    (1.5, (0.12, 0.0, 0.06, 0.0)),
    *_STOP,
)

SCHEDULES: dict[str, Legs] = {"demo": DEMO_DRIVE, "weave": WEAVE_DRIVE, "shear": SHEAR_DRIVE}
"""The scripted drives of the benchmark, by name."""


@dataclass(frozen=True)
class Recording:
    """Observations of one scripted drive at every control period (K + 1 of them).

    Attributes
    ----------
    schedule, seed : str, int
        The drive's name in :data:`SCHEDULES` and the world's seed.
    t : np.ndarray, shape (K+1,)
        Time stamps, s.
    psi : np.ndarray, shape (K+1, 4)
        Robot positions [x1, y1, x2, y2] (eq. 2).
    q : np.ndarray, shape (K+1, m, 2)
        Tube feature points q_j, robot 1 to robot 2.
    p_t : np.ndarray, shape (K+1, 2)
        Centre of the object's minimum enclosing circle.
    """

    schedule: str
    seed: int
    t: np.ndarray
    psi: np.ndarray
    q: np.ndarray
    p_t: np.ndarray


def record(scenario: Scenario, legs: Legs, seed: int = 0, schedule: str = "") -> Recording:
    """Run ``legs`` open loop in the scenario's world and record every control period."""
    from tubeherd.plants.sim import World

    steps = round(drive_duration(legs) / scenario.simulation.control_period)
    with World(scenario) as world:
        obs = world.reset(seed)
        observations = [obs]
        for _ in range(steps):
            obs = world.step(scripted_command(obs.t, legs))
            observations.append(obs)
    return Recording(
        schedule=schedule,
        seed=seed,
        t=np.array([o.t for o in observations]),
        psi=np.array([o.psi for o in observations]),
        q=np.array([o.markers for o in observations]),
        p_t=np.array([minimum_enclosing_circle(o.object_outline)[0] for o in observations]),
    )


# ----------------------------------------------------------------------- estimators


class PriorOnly:
    """The no-learning baseline: J stays the prior (eq. 2 or 6 with J = J_prior)."""

    def __init__(self, prior: np.ndarray) -> None:
        self.prior = np.array(prior, dtype=float)

    @property
    def J(self) -> np.ndarray:
        return self.prior.copy()

    def reset(self) -> None:
        pass

    def update(self, dq: np.ndarray, dpsi: np.ndarray) -> np.ndarray:
        return self.J

    def predict(self, dpsi: np.ndarray) -> np.ndarray:
        return self.prior @ np.asarray(dpsi, dtype=float).reshape(4)


@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator to evaluate: ``kind`` of :func:`~tubeherd.model.estimation.make_estimator`
    with keyword arguments ``kw``, or ``"prior"`` for :class:`PriorOnly`."""

    kind: str
    kw: dict[str, Any] = field(default_factory=dict)

    def build(self, prior: np.ndarray) -> Any:
        if self.kind == "prior":
            return PriorOnly(prior)
        return make_estimator(self.kind, prior, **self.kw)

    def describe(self) -> str:
        if self.kind == "prior":
            return "prior only (no learning)"
        return f"{self.kind} " + ", ".join(f"{k}={v:g}" for k, v in self.kw.items())


def estimator_specs(scenario: Scenario) -> tuple[EstimatorSpec, dict[str, EstimatorSpec]]:
    """The scenario's estimator (``controller.estimator``, built as the controllers
    build it) and the variants: least squares with windows 5, 10, 20, 40 at the
    scenario's ridge, Broyden with its default gain at the scenario's ridge, least
    squares with window 10 at a 100 times weaker ridge (1e-6 m^2), and the prior-only
    baseline."""
    e = scenario.controller.estimator
    default = EstimatorSpec(e.kind, {"window": e.window, "ridge": e.ridge})
    variants = {
        f"lsq_w{w}": EstimatorSpec("lsq", {"window": w, "ridge": e.ridge}) for w in (5, 10, 20, 40)
    }
    variants["broyden"] = EstimatorSpec("broyden", {"ridge": e.ridge})
    # A weak pull to the prior (it weighs like 1 mm of motion): better one step ahead
    # open loop, worse in the closed loop, where J is used 30 steps ahead.
    variants["lsq_w10_ridge1e-6"] = EstimatorSpec("lsq", {"window": 10, "ridge": 1e-6})
    variants["prior_only"] = EstimatorSpec("prior")
    return default, variants


# ----------------------------------------------------------------------- evaluation


@dataclass
class Errors:
    """Pooled prediction errors of one estimator over recordings (all in m)."""

    marker_one_step: list[np.ndarray] = field(default_factory=list)  # per marker and step
    tube_sum_ns: list[float] = field(default_factory=list)  # sum_j over markers, N_s ahead
    object_one_step: list[np.ndarray] = field(default_factory=list)  # signed (2,)
    object_ns: list[np.ndarray] = field(default_factory=list)  # signed (2,)
    excitation: list[float] = field(default_factory=list)


def dragged_steps(p_t: np.ndarray, threshold: float) -> np.ndarray:
    """(K,) whether the object moved more than ``threshold`` from step k to k + 1."""
    return np.linalg.norm(np.diff(p_t, axis=0), axis=1) > threshold


def evaluate(
    rec: Recording,
    spec: EstimatorSpec,
    N_s: int = 4,
    drag_threshold: float = 5e-4,
    min_motion: float = 1e-4,
    out: Errors | None = None,
) -> Errors:
    """Replay one recording through a J estimator (eq. 2) and a J_t estimator (eq. 6).

    At every step k the estimators are first updated with the sample k-1 -> k, then
    predict k -> k+1 (and, with J frozen, k -> k+N_s). Steps in which the robots move
    less than ``min_motion`` (m) over the predicted interval are not scored (they
    would add exact zeros). The J_t estimator starts from the prior when the object is
    first seen moving, as the runner starts the transport controller afresh at the
    stage switch; object errors are scored only from then on and only over intervals
    in which the object moved more than ``drag_threshold`` a step (it is dragged).

    Returns
    -------
    Errors
        ``out`` (or a new one) with this recording's errors appended.
    """
    out = Errors() if out is None else out
    psi, q, p_t = rec.psi, rec.q, rec.p_t
    K, m = len(psi) - 1, q.shape[1]
    est = spec.build(marker_prior(m))
    est_t = spec.build(object_prior())
    dragged = dragged_steps(p_t, drag_threshold)
    transport = False
    for k in range(K):
        if k >= 1:
            est.update(q[k] - q[k - 1], psi[k] - psi[k - 1])
            if not transport and dragged[k - 1]:
                transport = True  # first motion of the object seen: transport starts
            if transport:
                est_t.update(p_t[k] - p_t[k - 1], psi[k] - psi[k - 1])
        J, J_t = est.J, est_t.J
        if np.linalg.norm(psi[k + 1] - psi[k]) >= min_motion:
            pred = q[k] + (J @ (psi[k + 1] - psi[k])).reshape(m, 2)
            out.marker_one_step.append(np.linalg.norm(pred - q[k + 1], axis=1))
            out.excitation.append(getattr(est, "excitation", 0.0))
            if transport and dragged[k]:
                out.object_one_step.append(p_t[k] + J_t @ (psi[k + 1] - psi[k]) - p_t[k + 1])
        if k + N_s <= K:
            dpsi = psi[k + N_s] - psi[k]
            if np.linalg.norm(dpsi) >= min_motion:
                pred = q[k] + (J @ dpsi).reshape(m, 2)
                out.tube_sum_ns.append(float(np.linalg.norm(pred - q[k + N_s], axis=1).sum()))
                if transport and dragged[k : k + N_s].all():
                    out.object_ns.append(p_t[k] + J_t @ dpsi - p_t[k + N_s])
    return out


def _stats(x: np.ndarray, bound: float | None = None) -> dict[str, float]:
    x = np.asarray(x, dtype=float).ravel()
    if not len(x):
        return {"median": float("nan"), "p95": float("nan"), "n": 0}
    s = {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "n": int(len(x))}
    if bound is not None:
        s["fraction_within"] = float(np.mean(np.abs(x) <= bound))
    return s


def _signed(e: list[np.ndarray], bound: float) -> dict[str, Any]:
    """Figures of signed (x, y) object errors p_t^p - p_t: per component the median and
    p95 of its magnitude, the fraction within +-bound, and the signed median, p5 and
    p95; for the norm its median, p95 and the fraction within bound."""
    a = np.array(e).reshape(-1, 2)
    out: dict[str, Any] = {}
    for i, c in enumerate("xy"):
        s = _stats(np.abs(a[:, i]), bound)
        s["median_signed"] = float(np.median(a[:, i])) if len(a) else float("nan")
        s["p5_signed"] = float(np.percentile(a[:, i], 5)) if len(a) else float("nan")
        s["p95_signed"] = float(np.percentile(a[:, i], 95)) if len(a) else float("nan")
        out[c] = s
    out["norm"] = _stats(np.linalg.norm(a, axis=1) if len(a) else a[:, 0], bound)
    return out


def summarise(err: Errors, tube_bound: float = 0.06, object_bound: float = 0.03) -> dict[str, Any]:
    """The figures of one estimator (m), as in the JSON output."""
    return {
        "marker_one_step_error_m": _stats(np.concatenate(err.marker_one_step)),
        "tube_sum_ns_step_error_m": _stats(np.array(err.tube_sum_ns), tube_bound),
        "object_one_step_error_m": _signed(err.object_one_step, object_bound),
        "object_ns_step_error_m": _signed(err.object_ns, object_bound),
        "excitation_median": float(np.median(err.excitation)),
    }


def merge(parts: Sequence[Errors]) -> Errors:
    """The errors of several replays pooled into one."""
    out = Errors()
    for p in parts:
        for f in fields(Errors):
            getattr(out, f.name).extend(getattr(p, f.name))
    return out


def evaluate_all(
    recordings: Sequence[Recording], specs: dict[str, EstimatorSpec], N_s: int = 4
) -> dict[str, dict[str, Any]]:
    """:func:`summarise` of every estimator over all recordings, and per schedule
    (under ``by_schedule``)."""
    result: dict[str, dict[str, Any]] = {}
    for name, spec in specs.items():
        per_rec = [(rec.schedule, evaluate(rec, spec, N_s)) for rec in recordings]
        result[name] = summarise(merge([e for _, e in per_rec]))
        by_schedule: dict[str, dict[str, Any]] = {}
        for schedule in dict.fromkeys(s for s, _ in per_rec):
            e = merge([e for s, e in per_rec if s == schedule])
            by_schedule[schedule] = {
                "marker_one_step_error_m": _stats(np.concatenate(e.marker_one_step)),
                "tube_sum_ns_step_error_m": _stats(np.array(e.tube_sum_ns), 0.06),
                "object_one_step_norm_m": _signed(e.object_one_step, 0.03)["norm"],
            }
        result[name]["by_schedule"] = by_schedule
    return result


# ------------------------------------------------------------------------ benchmark


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``args.runs`` seeds of every drive; ``args.json`` silences the table."""
    return bench_estimation(args.runs, quiet=args.json)


def bench_estimation(runs: int = 5, quiet: bool = False) -> dict[str, Any]:
    """Prediction errors of the scenario's estimator, its variants and the prior-only
    baseline on ``runs`` seeds of every drive in :data:`SCHEDULES`."""
    sc = load_scenario("demo")
    N_s = sc.controller.control_steps
    recordings = [
        record(sc, legs, seed, name) for name, legs in SCHEDULES.items() for seed in range(runs)
    ]
    default, variants = estimator_specs(sc)
    figures = evaluate_all(recordings, {"default": default, **variants}, N_s)
    d = figures.pop("default")
    marker_step = np.concatenate(
        [np.linalg.norm(np.diff(r.q, axis=0), axis=2).ravel() for r in recordings]
    )
    moving = marker_step[marker_step > 1e-4]
    result: dict[str, Any] = {
        "scenario": sc.name,
        "schedules": list(SCHEDULES),
        "seeds_per_schedule": runs,
        "control_period_s": sc.simulation.control_period,
        "N_s": N_s,
        "default_estimator": default.describe(),
        "marker_step_length_m_median": float(np.median(moving)),
        **d,
        "variants": {
            name: {"estimator": variants[name].describe(), **f} for name, f in figures.items()
        },
    }
    if not quiet:
        _print_table(result, d)
    return result


def _print_table(result: dict[str, Any], d: dict[str, Any]) -> None:
    mm = 1e3
    print(
        f"estimation benchmark: {result['scenario']}, drives {', '.join(result['schedules'])} x "
        f"{result['seeds_per_schedule']} seeds, dt {result['control_period_s']} s, "
        f"N_s {result['N_s']}; "
        f"markers move {result['marker_step_length_m_median'] * mm:.1f} mm a step (median)"
    )
    print(
        f"{'estimator':<18} {'marker 1-step mm':>17} {'tube sum N_s-step mm':>27} "
        f"{'object 1-step mm':>24} {'object N_s-step mm':>24}"
    )
    print(
        f"{'':<18} {'median':>8} {'p95':>8} {'median':>8} {'p95':>8} {'<=6cm':>9} "
        f"{'median':>7} {'p95':>7} {'<=3cm':>8} {'median':>7} {'p95':>7} {'<=3cm':>8}"
    )
    rows = [("default", d), *result["variants"].items()]
    for name, f in rows:
        m1, ts = f["marker_one_step_error_m"], f["tube_sum_ns_step_error_m"]
        o1, on = f["object_one_step_error_m"]["norm"], f["object_ns_step_error_m"]["norm"]
        print(
            f"{name:<18} {m1['median'] * mm:8.2f} {m1['p95'] * mm:8.2f} "
            f"{ts['median'] * mm:8.1f} {ts['p95'] * mm:8.1f} {100 * ts['fraction_within']:8.1f}% "
            f"{o1['median'] * mm:7.2f} {o1['p95'] * mm:7.2f} {100 * o1['fraction_within']:7.1f}% "
            f"{on['median'] * mm:7.2f} {on['p95'] * mm:7.2f} {100 * on['fraction_within']:7.1f}%"
        )
    print(
        f"default = {result['default_estimator']} (the scenario's controller.estimator); "
        f"prior_only is the baseline"
    )
    o1, on = d["object_one_step_error_m"], d["object_ns_step_error_m"]
    for label, o in (("1-step", o1), ("N_s-step", on)):
        print(
            f"default object {label:<8} signed x: median {o['x']['median_signed'] * mm:+.2f}, "
            f"p5..p95 {o['x']['p5_signed'] * mm:+.2f}..{o['x']['p95_signed'] * mm:+.2f} mm; "
            f"y: median {o['y']['median_signed'] * mm:+.2f}, "
            f"p5..p95 {o['y']['p5_signed'] * mm:+.2f}..{o['y']['p95_signed'] * mm:+.2f} mm "
            f"({o['norm']['n']} dragged samples)"
        )
    print("per drive, marker 1-step median / tube-sum N_s-step median (mm):")
    for name, f in rows:
        parts = [
            f"{s} {b['marker_one_step_error_m']['median'] * mm:.2f}"
            f"/{b['tube_sum_ns_step_error_m']['median'] * mm:.1f}"
            for s, b in f["by_schedule"].items()
        ]
        print(f"  {name:<18} " + "   ".join(parts))
