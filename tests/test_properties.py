"""Property tests: any input either works or raises a PsychicError; nothing is NaN.

The validators are checked against an independent statement of the contract; the
estimators on random valid trajectories with irregular sampling, zero increments, jumps, reaching
motion and quantisation, where every learned array must be finite and within its range.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from psychic import (
    InsufficientDataError,
    JumpDetector,
    KramersMoyal,
    PsychicError,
    Trajectory,
    load_trajectory,
    save_trajectory,
)

SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
# Regression properties for bugs found here (overflowing steps, CSV-hostile axis names):
# explicit examples first, then generation, no shrinking.
KNOWN_BUG = {**SETTINGS, "report_multiple_bugs": False, "phases": [Phase.explicit, Phase.generate]}
KM_VARIANTS = ({}, {"jump_method": "moments"}, {"window_kind": "causal"})
BAD_VALUES = (np.nan, np.inf, -np.inf)
# Objects that are not arrays of numbers at all: each must be refused with a PsychicError.
ODD_OBJECTS = (None, "abc", [[1.0, 2.0], [3.0]], {"a": 1}, 1j, object())

moderate = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


# --------------------------------------------------------------------- constructor
@st.composite
def maybe_poisoned(draw, shape):
    """A float array of ``shape`` with, sometimes, one NaN or inf in it."""
    arr = draw(hnp.arrays(float, shape, elements=moderate))
    if arr.size and draw(st.integers(0, 3)) == 0:
        flat = arr.reshape(-1)
        flat[draw(st.integers(0, arr.size - 1))] = draw(st.sampled_from(BAD_VALUES))
    return arr


@st.composite
def time_axes(draw):
    n = draw(st.integers(0, 30))
    kind = draw(st.sampled_from(["increasing", "duplicated", "decreasing", "random", "2-D", "scalar"]))
    if kind == "scalar":
        return draw(moderate)
    if kind == "2-D":
        return draw(maybe_poisoned((n, draw(st.integers(1, 2)))))
    values = draw(hnp.arrays(float, n, elements=moderate, unique=kind != "random"))
    if kind == "increasing":
        values = np.sort(values)
    elif kind == "decreasing":
        values = np.sort(values)[::-1]
    elif kind == "duplicated" and n >= 2:
        values = np.sort(values)
        i = draw(st.integers(1, n - 1))
        values[i] = values[i - 1]
    if n and draw(st.integers(0, 4)) == 0:
        values[draw(st.integers(0, n - 1))] = draw(st.sampled_from(BAD_VALUES))
    return values.tolist() if draw(st.booleans()) else values


@st.composite
def constructor_inputs(draw):
    t = draw(time_axes())
    n = int(np.size(t))
    d = draw(st.integers(1, 4))
    x_shape = draw(st.sampled_from([(n,), (n, d), (n + 1, d), (max(n - 1, 0), d), (n, 0), (n, d, 1)]))
    x = draw(maybe_poisoned(x_shape))
    goal_kind = draw(st.sampled_from(["none", "ok", "row", "empty", "wrong-D", "wrong-row", "3-D"]))
    k = draw(st.integers(1, 3))
    goals = {
        "none": None,
        "ok": lambda: draw(maybe_poisoned((k, d))),
        "row": lambda: draw(maybe_poisoned((d,))),
        "empty": lambda: np.zeros((0, d)),
        "wrong-D": lambda: draw(maybe_poisoned((k, d + draw(st.sampled_from([-1, 1, 2]))))),
        "wrong-row": lambda: draw(maybe_poisoned((d + 1,))),
        "3-D": lambda: draw(maybe_poisoned((k, d, 1))),
    }[goal_kind]
    goals = goals() if callable(goals) else goals
    # Now and then, something that is not an array of numbers at all.
    odd = draw(st.sampled_from(["none"] * 8 + ["t", "x", "goals"]))
    if odd != "none":
        obj = draw(st.sampled_from([o for o in ODD_OBJECTS if not (odd == "goals" and o is None)]))
        t, x, goals = (obj if odd == "t" else t, obj if odd == "x" else x, obj if odd == "goals" else goals)
    return t, x, goals, odd != "none"


def contract_accepts(t, x, goals) -> bool:
    """The contract written independently of the implementation: what Trajectory must accept."""
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        return False
    if x.ndim != 2 or x.shape[0] != t.size or x.shape[1] < 1 or not np.all(np.isfinite(x)):
        return False
    if goals is not None:
        g = np.asarray(goals, dtype=float)
        if g.ndim not in (1, 2) or not np.all(np.isfinite(g)):
            return False
        if (g.reshape(1, -1) if g.ndim == 1 else g).shape[1] != x.shape[1]:
            return False
    return True


@settings(max_examples=400, **SETTINGS)
@given(constructor_inputs())
def test_trajectory_constructs_or_raises_psychic_value_error(case):
    t, x, goals, odd = case
    try:
        traj = Trajectory(t, x, goals=goals)
    except PsychicError as exc:
        assert isinstance(exc, ValueError)
        assert odd or not contract_accepts(t, x, goals), f"valid input refused: {exc}"
        return
    assert not odd and contract_accepts(t, x, goals), "invalid input accepted"
    np.testing.assert_array_equal(traj.t, np.asarray(t, dtype=float))
    np.testing.assert_array_equal(traj.x, np.asarray(x, dtype=float))
    assert np.all(np.diff(traj.t) > 0)
    assert not traj.t.flags.writeable and not traj.x.flags.writeable
    if goals is None or np.size(goals) == 0:
        assert traj.goals is None
    else:
        np.testing.assert_array_equal(traj.goals, np.asarray(goals, dtype=float).reshape(-1, traj.n_axes))


@settings(max_examples=50, **KNOWN_BUG)
@example(t=[-1e308, 1e308])
@given(t=hnp.arrays(float, st.integers(2, 5), elements=st.floats(allow_nan=False, allow_infinity=False)))
def test_trajectory_with_extreme_times_has_finite_steps_or_raises(t):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # as the project's pytest config does
        try:
            traj = Trajectory(t, np.zeros((len(t), 1)))
        except PsychicError:
            return
    assert np.all(np.isfinite(traj.dt))


# ---------------------------------------------------------------------- estimators
@st.composite
def trajectories(draw, min_t: int = 12, max_t: int = 300):
    """Valid trajectories that stress the estimators, with the bookkeeping to check them.

    Returns ``(traj, still)``: ``still[k]`` is True when axis k never moves.
    """
    n_t = draw(st.integers(min_t, max_t))
    dim = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    dt_kind = draw(st.sampled_from(["regular", "uniform", "two-rate", "ramp"]))
    if dt_kind == "regular":
        dt = np.full(n_t - 1, draw(st.floats(0.01, 0.2)))
    elif dt_kind == "uniform":
        dt = rng.uniform(0.01, 0.2, n_t - 1)
    elif dt_kind == "two-rate":
        dt = rng.choice([0.01, 0.2], n_t - 1)
    else:
        dt = np.linspace(0.01, 0.2, n_t - 1)[:: draw(st.sampled_from([1, -1]))]
    t = draw(st.sampled_from([0.0, 3.7, -20.0, 1e4])) + np.concatenate([[0.0], np.cumsum(dt)])

    constant = draw(st.integers(0, 5)) == 0
    x = np.empty((n_t, dim))
    for k in range(dim):
        scale = 0.0 if constant else draw(st.sampled_from([0.0, 1e-5, 1e-3, 0.02, 0.3]))
        drift = 0.0 if constant else draw(st.sampled_from([0.0, 0.0, 0.05, -0.8]))
        noise = draw(st.sampled_from(["normal", "student-3", "laplace"]))
        e = {
            "normal": rng.standard_normal,
            "student-3": lambda n: rng.standard_t(3, n),
            "laplace": lambda n: rng.laplace(0.0, 1.0, n),
        }[noise](n_t - 1)
        inc = drift * dt + scale * np.sqrt(dt) * e
        hold = draw(st.sampled_from([0.0, 0.0, 0.3, 0.9]))  # stretches with the hand at rest
        inc[rng.uniform(size=n_t - 1) < hold] = 0.0
        if not constant:
            for _ in range(draw(st.integers(0, 4))):  # occasional big jumps
                inc[rng.integers(n_t - 1)] += draw(st.sampled_from([-1.0, -0.1, 0.05, 0.5]))
        pos = np.concatenate([[0.0], np.cumsum(inc)])
        if not constant and draw(st.integers(0, 3)) == 0:  # a fast reach (drift leakage)
            width = draw(st.sampled_from([0.05, 0.3, 1.0]))
            amplitude = draw(st.sampled_from([0.05, 0.6]))
            pos = pos + amplitude * 0.5 * (1.0 + np.tanh((t - np.median(t)) / (2.0 * width)))
        quantum = draw(st.sampled_from([None, None, None, 1e-4, 1e-3]))
        if quantum is not None:  # a sensor with finite resolution: many exactly-zero steps
            pos = np.round(pos / quantum) * quantum
        x[:, k] = pos + draw(st.sampled_from([0.0, 0.3, -1.0, 50.0]))
    assert np.all(np.isfinite(x))
    still = np.all(np.diff(x, axis=0) == 0.0, axis=0)
    return Trajectory(t, x), still


def check_km(km: KramersMoyal, traj: Trajectory, still: np.ndarray) -> None:
    n, dim = traj.n_samples - 1, traj.n_axes
    arrays = ("m1_", "m2_", "m4_", "m6_", "jump_var_", "jump_rate_", "diffusion_", "residuals_")
    for name in (*arrays, "residual_scale_"):
        value = getattr(km, name)
        assert value.shape == (n, dim), name
        assert np.all(np.isfinite(value)), f"{name} not finite at {np.argwhere(~np.isfinite(value))[:3]}"
    # The diffusion variance per unit sigma² of each residual (per step, or per step and axis).
    assert km.step_weight_.shape in ((n,), (n, dim))
    assert np.all(np.isfinite(km.step_weight_)) and np.all(km.step_weight_ > 0)
    for field, value in km.global_._asdict().items():
        assert value.shape == (dim,), field
        assert np.all(np.isfinite(value)), f"global_.{field} = {value}"
    for local, whole in ((km.jump_rate_, km.global_.jump_rate), (km.jump_var_, km.global_.jump_var)):
        assert np.all(local >= 0) and np.all(whole >= 0)
    assert np.all(km.diffusion_ > 0) and np.all(km.global_.diffusion > 0)
    for name in ("m2_", "m4_", "m6_"):  # even moments
        assert np.all(getattr(km, name) >= 0), name
    # An axis that never moves has no moments, no residuals, no jumps, and sigma² at the floor.
    for k in np.flatnonzero(still):
        for name in ("m1_", "m2_", "m4_", "m6_", "residuals_", "jump_rate_", "jump_var_"):
            assert np.all(getattr(km, name)[:, k] == 0.0), (name, k)
        assert np.all(km.diffusion_[:, k] == km.diffusion_floor)
        assert km.global_.jump_rate[k] == 0.0 and km.global_.diffusion[k] == km.diffusion_floor


@pytest.mark.slow
@settings(max_examples=150, **SETTINGS)
@given(trajectories())
def test_kramers_moyal_learns_finite_values(case):
    traj, still = case
    for params in KM_VARIANTS:
        km = KramersMoyal(**params).fit(traj)
        check_km(km, traj, still)


# From 13 samples, the detector's minimum (the shortest record whose Q-ratio has two lags).
@pytest.mark.slow
@settings(max_examples=100, **SETTINGS)
@given(
    trajectories(min_t=13),
    st.sampled_from([200, 50, 10]),
    st.sampled_from([3.25, "model"]),
)
def test_jump_detector_learns_finite_values(case, window, threshold):
    traj, still = case
    n, dim = traj.n_samples - 1, traj.n_axes
    det = JumpDetector(window, threshold=threshold).fit(traj)
    for name, shape in (("scores_", (n, dim)), ("joint_scores_", (n,)), ("z_", (n, dim))):
        value = getattr(det, name)
        assert value.shape == shape, name
        assert np.all(np.isfinite(value)), name
    assert det.posterior_.shape == (n, dim)
    assert np.all((det.posterior_ >= 0) & (det.posterior_ <= 1))
    assert det.jumps_.dtype == bool and det.jumps_.shape == (n, dim)
    assert det.synchronous_.dtype == bool and det.synchronous_.shape == (n,)
    assert np.all(det.jumps_[det.synchronous_]), "a synchronous jump must be a jump on every axis"
    if dim == 1:
        np.testing.assert_array_equal(det.synchronous_, det.jumps_[:, 0])
    q = det.q_ratio_
    assert q.slope.shape == (dim,) and np.all(np.isfinite(q.slope))
    assert np.all(np.isfinite(q.q)) and np.all(q.q >= 0)
    assert set(q.verdict) <= {"jumpy", "diffusive"} and len(q.verdict) == dim
    for k in np.flatnonzero(still):
        assert not det.jumps_[:, k].any(), f"jumps flagged on axis {k}, which never moves"
        assert np.all(det.z_[:, k] == 0.0) and np.all(det.posterior_[:, k] == 0.0)


@settings(max_examples=60, **SETTINGS)
@given(trajectories(min_t=2, max_t=13))
def test_short_records_raise_insufficient_data_or_work(case):
    traj, still = case
    for params in KM_VARIANTS:
        km = KramersMoyal(**params)
        if traj.n_samples < km.min_samples:
            with pytest.raises(InsufficientDataError, match="traj: needs at least"):
                km.fit(traj)
        else:
            check_km(km.fit(traj), traj, still)
    if traj.n_samples < 13:
        with pytest.raises(InsufficientDataError, match="traj: needs at least 13"):
            JumpDetector().fit(traj)
    else:
        assert JumpDetector().fit(traj).jumps_.shape == (traj.n_samples - 1, traj.n_axes)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_jump_detector_works_at_its_declared_minimum(dim):
    rng = np.random.default_rng(dim)
    t = np.cumsum(rng.uniform(0.01, 0.2, 13))
    traj = Trajectory(t, np.cumsum(rng.normal(0, 0.01, (13, dim)), axis=0))
    det = JumpDetector().fit(traj)
    assert det.jumps_.shape == (12, traj.n_axes)
    assert det.q_ratio_.lags.tolist() == [1, 2]
    with pytest.raises(InsufficientDataError, match="traj: needs at least 13 samples"):
        JumpDetector().fit(traj.slice(0, 12))


# ----------------------------------------------------------------------- file I/O
json_scalars = st.none() | st.booleans() | st.integers() | moderate | st.text(max_size=8)
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6,
)
plain_axis_names = st.text("abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=6).filter(
    lambda a: a != "t"  # "t" is the time column
)


@st.composite
def valid_trajectories(draw, axis_names=plain_axis_names):
    n_t = draw(st.integers(2, 30))
    dim = draw(st.integers(1, 4))
    t = np.sort(draw(hnp.arrays(float, n_t, elements=moderate, unique=True)))
    x = draw(hnp.arrays(float, (n_t, dim), elements=st.floats(allow_nan=False, allow_infinity=False)))
    k = draw(st.integers(0, 3))
    goals = draw(st.none() | hnp.arrays(float, (k, dim), elements=moderate))
    axes = draw(st.none() | st.lists(axis_names, min_size=dim, max_size=dim, unique=True).map(tuple))
    name = draw(st.text(max_size=12))
    meta = draw(st.dictionaries(st.text(max_size=8), json_values, max_size=4))
    return Trajectory(t, x, goals=goals, name=name, meta=meta, axes=axes)


@settings(max_examples=150, **SETTINGS)
@given(valid_trajectories(), st.sampled_from([".npz", ".csv"]))
def test_save_load_round_trip_is_exact(traj, fmt):
    with tempfile.TemporaryDirectory() as tmp:
        path = save_trajectory(traj, Path(tmp) / f"rec{fmt}")
        back = load_trajectory(path)
    assert back == traj
    np.testing.assert_array_equal(back.t, traj.t)  # bit-exact, -0.0 and subnormals included
    np.testing.assert_array_equal(np.signbit(back.x), np.signbit(traj.x))
    assert back.axes == traj.axes and back.name == traj.name and back.meta == traj.meta


@settings(max_examples=50, **KNOWN_BUG)
@example(axes=("a,b",))
@given(axes=st.lists(st.text(min_size=1, max_size=4), min_size=1, max_size=3, unique=True).map(tuple))
def test_csv_round_trip_keeps_any_accepted_axis_names(axes):
    try:
        traj = Trajectory(np.arange(3.0), np.zeros((3, len(axes))), axes=axes)
    except PsychicError:
        return  # refusing such names at the boundary would also satisfy the contract
    with tempfile.TemporaryDirectory() as tmp:
        back = load_trajectory(save_trajectory(traj, Path(tmp) / "rec.csv"))
    assert back == traj
