"""psychic.online.OnlineInference: online equals offline, bounded state, detection and goal scores.

Measured (pysindy 2.1.0, numpy 2.4.6, scipy 1.17.1), figures beside each assertion:
- SINDy drift at checkpoints 30, 100, 300, T against pysindy's SSR (``fit_polynomial``) on the same
  prefix with the online goal track: max |ours - pysindy| / max(1, max |pysindy|) 1.2e-12
  (degree 1), 1.1e-11 (degree 2), 1.3e-12 (degree 3), 3.5e-10 with irregular sampling (degree 2,
  the sums-only unbias step: ε cond(X_S)², cond 2.6e3). Where the prefix's goal is constant the
  normalised columns 1 and g (x and x g) are identical and pysindy's pick between them is a
  rounding tie: there the fitted values agree (1.4e-14) instead.
- Jumps of 5 step stds, abrupt goal switches: pooled online F1 0.813 (P 0.864, R 0.768) vs the
  offline JumpDetector's 0.886 on the same records.
- Goals (20 default two-goal records): det accuracy 0.909 online, 0.909 offline, NN 0.836.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

from psychic import JumpDetector, NLLOperator, PsychicError, Trajectory
from psychic._ssr import polynomial_features, polynomial_powers
from psychic.goal_metrics import goal_metrics
from psychic.goals import GoalTracker
from psychic.online import Belief, OnlineInference
from psychic.settle import SortedWindow
from psychic.trajectory import nearest_goal_index

DT = 0.05
STEP_STD = 0.02 * np.sqrt(DT)  # per-step diffusion standard deviation of the simulator
SSR = {"alpha": 1e-6, "criteria": "coefficient_value", "normalize_columns": True}  # the default
CHECKPOINTS = (30, 100, 300)  # and the whole record


def _stream(traj, goals="known", mode="det", **kw) -> list[Belief]:
    known = isinstance(goals, str) and goals == "known"
    return OnlineInference(DT, traj.goals if known else goals, mode, **kw).run(traj)


def _drift(b: Belief) -> np.ndarray:
    """The belief model's drift coefficients (D, p), in the library's order."""
    return np.vstack([t.coef for t in b.model.drift_])


def _prf(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    tp = int(np.sum(pred & truth))
    p = tp / max(int(pred.sum()), 1)
    r = tp / max(int(truth.sum()), 1)
    return p, r, 2 * p * r / max(p + r, 1e-12)


# --------------------------------------------------------------------------- online == offline
def _compare_with_pysindy(traj, beliefs, degree) -> tuple[float, int, float]:
    """Worst scaled coefficient error, number of rounding ties, worst fitted-value error on ties."""
    pytest.importorskip("pysindy")
    from psychic.polynomial import fit_polynomial

    goal = np.array([b.goal for b in beliefs])  # the strategy's goal track: the control input
    powers = polynomial_powers(degree)
    worst, ties, tie_fit = 0.0, 0, 0.0
    for n in (*CHECKPOINTS, traj.n_samples):
        drift = _drift(beliefs[n - 1])  # after sample n - 1: n - 1 steps seen
        assert drift.shape == (traj.n_axes, powers.shape[0])
        for a in range(traj.n_axes):
            x, u = traj.x[: n - 1, a], goal[: n - 1, a]
            target = np.diff(traj.x[:n, a]) / np.diff(traj.t[:n])
            ref = fit_polynomial(x, traj.t[: n - 1], target, u, degree, SSR, ("x", "g"))
            np.testing.assert_array_equal(ref.powers, powers)
            ours, coef = drift[a], ref.coef
            if np.array_equal(ours != 0, coef != 0):
                worst = max(worst, float(np.max(np.abs(ours - coef)) / max(1.0, np.max(np.abs(coef)))))
                continue
            # Only a constant goal on the prefix may change the support: then 1 and g (x and
            # x g, ...) are the same normalised column and the pick is a tie. Same model.
            assert np.ptp(u) == 0.0, (n, a, ours, coef)
            assert np.count_nonzero(ours) == np.count_nonzero(coef)
            theta = polynomial_features(x, u, powers)
            fit = theta @ coef
            tie_fit = max(tie_fit, float(np.max(np.abs(theta @ ours - fit)) / np.max(np.abs(fit))))
            ties += 1
    return worst, ties, tie_fit


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("mode", ["nn", "det", "disc"])
def test_online_drift_equals_pysindy_on_the_prefix(sim, mode, degree):
    """Two 30 s two-goal records at 20 Hz; measured worst scaled error 1.2e-12 (degree 1),
    1.1e-11 (degree 2); seed 5 has 2 ties at n = 30 (nn, det, degree 2), fitted values 1.4e-14."""
    ties = 0
    for seed in (0, 5):
        traj = sim("two-goal", seed, duration=30.0).trajectory
        worst, n_ties, tie_fit = _compare_with_pysindy(traj, _stream(traj, mode=mode, degree=degree), degree)
        assert worst <= 1e-8, (seed, worst)  # absolute on unit-scale coefficients
        assert tie_fit <= 1e-10, (seed, tie_fit)
        ties += n_ties
    assert ties <= 2  # the comparison is of coefficients, not only of fits


def test_online_drift_degree3_equals_pysindy(sim):
    """Degree 3 (per-axis QR factor): measured 1.3e-12 scaled (1.4e-8 absolute on coefficients
    of 1.1e4 at n = 30)."""
    traj = sim("two-goal", 0, duration=30.0).trajectory
    worst, ties, _ = _compare_with_pysindy(traj, _stream(traj, degree=3), 3)
    assert worst <= 1e-8 and ties == 0, (worst, ties)


def test_online_drift_equals_pysindy_with_irregular_sampling(sim):
    """jitter = 0.3 (dt varies by ±30 %): the target is the increment over each step's own dt.
    Measured 3.5e-10 (det, degree 2: the sums-only unbias step on a z axis with three goal
    values, cond(X_S) = 2.6e3), 4.7e-12 (disc without known goals), 1.7e-12 (nn, degree 1)."""
    for seed in (0, 1):
        traj = sim("two-goal", seed, duration=30.0, jitter=0.3).trajectory
        assert np.ptp(np.diff(traj.t)) > 0.2 * DT
        for goals, mode, degree in (("known", "det", 2), (None, "disc", 2), ("known", "nn", 1)):
            beliefs = _stream(traj, goals, mode, degree=degree)
            worst, ties, _ = _compare_with_pysindy(traj, beliefs, degree)
            assert worst <= 1e-8 and ties == 0, (seed, mode, worst, ties)


def test_library_rows_equal_pysindys_products():
    """The streamed degree-1 library rows, written out as 1, x, g, against
    psychic._ssr.polynomial_features (pysindy's products), bit for bit, on 2000 random rows over
    60 decades with signed zeros."""
    from psychic.online_sindy import StreamingSindy

    rng = np.random.default_rng(0)
    powers = polynomial_powers(1)
    lib = StreamingSindy(3, powers, 1, {})
    for i in range(2000):
        x, g = (rng.normal(size=3) * 10 ** rng.uniform(-30, 30, 3) for _ in range(2))
        if i % 10 == 0:
            x[0], g[1] = 0.0, -0.0
        ref = np.stack([polynomial_features(x[a], g[a], powers)[0] for a in range(3)])
        assert lib.features(x, g).tobytes() == ref.tobytes(), (x, g)


def test_prediction_is_the_drift_step(sim):
    """prediction = x + mu(x, goal) horizon with the belief's own coefficients."""
    traj = sim("two-goal", 0, duration=30.0).trajectory
    for degree in (1, 2):
        beliefs = _stream(traj, degree=degree, horizon=0.3)
        powers = polynomial_powers(degree)
        for b, x in zip(beliefs[::50], traj.x[::50], strict=True):
            theta = polynomial_features(x, b.goal, powers)
            mu = np.einsum("ap,ap->a", theta, _drift(b))
            np.testing.assert_allclose(b.prediction, x + 0.3 * mu, rtol=0, atol=1e-14)
            assert b.horizon == 0.3
        if degree == 1:
            # The paper's drift theta (g - x): no intercept, the x and g coefficients opposite.
            # Measured theta 1.42, 0.96, 1.82 /s (x) and 1.32, 0.98, 1.83 (g): the simulator's
            # 2.5/s slowed by its 0.2 s onset filter and hesitations.
            c = _drift(beliefs[-1])
            assert np.all(c[:, 0] == 0) and np.all((c[:, 1] < -0.5) & (c[:, 1] > -2.5)), c
            assert np.all(np.abs(c[:, 1] + c[:, 2]) <= 0.15 * np.abs(c[:, 1])), c


# --------------------------------------------------------------------------- bounded state
def test_state_is_bounded_over_5000_samples(sim, monkeypatch):
    """A 250 s tour (5001 samples): every window stays within its configured size and no
    internal array or container grows; the work per sample is bounded (SortedWindow pushes:
    one per axis for jumps, one combined and one per axis for calm SNRs, one per axis for the
    goal belief's noise)."""
    traj = sim("tour", 0, duration=250.0).trajectory
    assert traj.n_samples >= 5000
    pushes = []
    original = SortedWindow.push

    def counting_push(self, v):
        pushes[-1] += 1
        original(self, v)

    monkeypatch.setattr(SortedWindow, "push", counting_push)
    oi = OnlineInference(DT, traj.goals, "det")
    d = traj.n_axes
    history = 400  # SettledScore's default calm history
    steps_max = int(np.ceil(oi.window_s / DT)) + 1
    km_max = int(np.ceil(oi.km_window_s / DT)) + 1
    evidence_max = int(np.ceil(oi.belief_params["evidence_s"] / DT)) + 1
    worst: dict[str, int] = {}

    def note(key, n):
        worst[key] = max(worst.get(key, 0), n)

    snapshots = {}
    for i, (t, x) in enumerate(zip(traj.t, traj.x, strict=True)):
        pushes.append(0)
        oi.update(t, x)
        for a, w in enumerate(oi._jumps._windows):
            assert len(w.srt) == len(w.order) <= oi.jump_window_steps
            note(f"jw{a}", len(w))
        settle = oi._settle
        note("settle_steps", len(settle._steps))
        note("settle_calm", len(settle._calm))
        for k, store in enumerate(settle._calm_axes):
            note(f"settle_calm{k}", len(store))
        note("km", len(oi._km._steps))
        note("recent", max(len(column) for column in oi._jumps._recent))  # one per axis
        note("evidence", len(oi._core._steps))
        for k, store in enumerate(oi._core._noise):
            note(f"noise{k}", len(store))
        if i in (2500, traj.n_samples - 1):
            snapshots[i] = _container_sizes(oi)
    assert all(worst[f"jw{a}"] == oi.jump_window_steps for a in range(d))  # full, never more
    assert worst["settle_steps"] <= steps_max and worst["km"] <= km_max, worst  # measured 10, 100
    # the calm-SNR histories fill up (400) and stop there
    assert worst["settle_calm"] == history and all(worst[f"settle_calm{k}"] == history for k in range(d))
    assert worst["recent"] == oi.detrend_steps
    assert worst["evidence"] <= evidence_max, worst  # measured 5
    assert all(worst[f"noise{k}"] == oi._core.history for k in range(d))  # 200, full and no more
    assert all(column.maxlen == oi.detrend_steps for column in oi._jumps._recent)
    # Nothing else grows between samples 2500 and 5000 (lengths of every array and container).
    assert snapshots[2500] == snapshots[traj.n_samples - 1]
    assert max(pushes) <= 3 * d + 1


def _container_sizes(oi) -> dict[str, int]:
    out = {}
    for name, v in vars(oi).items():
        if isinstance(v, np.ndarray):
            out[name] = v.size
        elif isinstance(v, list | tuple) or hasattr(v, "maxlen"):
            out[name] = len(v)
    for part in ("_settle", "_jumps", "_km", "_core", "_sindy"):
        for name, v in vars(getattr(oi, part)).items():
            if isinstance(v, np.ndarray) or hasattr(v, "maxlen"):
                out[f"{part}.{name}"] = len(v)
    return out


# --------------------------------------------------------------------------- jumps
@pytest.mark.slow
def test_online_jump_detection(sim):
    """10 two-goal 30 s records, fixed-size jumps of 5 step stds, abrupt drift (onset 0), no
    hesitation. Measured: online P 0.864, R 0.768, F1 0.813 (per record 0.73-0.91; 0.778 before
    the streaming test restarted its local drift at a drift change); offline JumpDetector on the
    same records P 0.851, R 0.924, F1 0.886. Online jump rate (the last belief's) 0.336/s against
    the true 0.378/s per axis."""
    preds, offline, truths, rates, true_rates = [], [], [], [], []
    for seed in range(10):
        s = sim(
            "two-goal", seed, duration=30.0, jump_dist="fixed", jump_var=(5 * STEP_STD) ** 2, onset_s=0.0,
            hesitation_rate=0.0,
        )  # fmt: skip
        beliefs = _stream(s.trajectory)
        preds.append(np.array([b.jump for b in beliefs[1:]]))  # beliefs[1:] <-> steps
        offline.append(JumpDetector().fit(s.trajectory).jumps_)
        truths.append(s.truth.jumps)
        rates.append(beliefs[-1].model.jump_rate(s.trajectory.x[-1], s.trajectory.x[-1])[0])
        true_rates.append(s.truth.jumps.sum(axis=0) / (s.trajectory.t[-1] - s.trajectory.t[0]))
        # synchronous flags mean every axis jumps
        sync = np.array([b.synchronous for b in beliefs[1:]])
        assert np.all(preds[-1][sync])
    truth = np.concatenate(truths)
    p, r, f1 = _prf(np.concatenate(preds), truth)
    p_off, r_off, f1_off = _prf(np.concatenate(offline), truth)
    assert f1 >= 0.78 and p >= 0.82 and r >= 0.72, (p, r, f1)
    assert f1_off >= 0.86, (p_off, r_off, f1_off)
    assert f1 >= f1_off - 0.1  # measured gap 0.073: the price of a causal, constant-cost test
    ratio = np.mean(rates) / np.mean(true_rates)
    assert 0.8 <= ratio <= 1.25, ratio  # measured 0.888


# --------------------------------------------------------------------------- goals
def test_online_det_beats_nn_and_matches_offline(sim):
    """20 default two-goal records. Measured accuracy: online det 0.909, NN 0.836 (det better on
    all 20), offline det 0.909 (per record within 0.010); mean post-switch latency (goal_metrics,
    hold 0.25 s) det 0.307 s, NN 0.605 s."""
    acc = {"det": [], "nn": [], "offline": []}
    latency = {"det": [], "nn": []}
    for seed in range(20):
        s = sim("two-goal", seed)
        traj, truth = s.trajectory, s.truth.goal_index
        for mode in ("det", "nn"):
            index = np.array([b.goal_index for b in _stream(traj, mode=mode)])
            m = goal_metrics(traj.t, index, truth)
            acc[mode].append(m.accuracy)
            latency[mode].extend(m.latencies[1:])
        acc["offline"].append(GoalTracker("det").fit(traj).accuracy(truth))
    det, nn, off = (np.array(acc[k]) for k in ("det", "nn", "offline"))
    assert det.mean() >= nn.mean() + 0.05, (det.mean(), nn.mean())
    assert np.sum(det > nn) >= 18
    assert abs(det.mean() - off.mean()) <= 0.01 and np.max(np.abs(det - off)) <= 0.03
    assert np.mean(latency["det"]) <= np.mean(latency["nn"]) - 0.2, latency


def test_online_disc_finds_a_hidden_goal(sim):
    """Pick at A, place at B, B left out of the known goals; 10 records of 15 s (about 11 s of
    dwelling at B). Measured: the dynamic goal's median distance to B over the dwell
    0.014-0.019 m; at the end of the dwell 0.006-0.020 m in 8 records (median 0.012), 0.034 and
    0.040 m in two (0.075 before the run-ahead was bounded by the reach); labelled discovered
    (-1) throughout the dwell."""
    at_end = []
    for seed in range(10):
        s = sim("two-goal", seed, duration=15.0)
        hidden = s.truth.goal_sequence[1]
        goals = s.trajectory.goals
        beliefs = _stream(s.trajectory, np.delete(goals, hidden, axis=0), "disc")
        dwell = np.flatnonzero(s.truth.dwelling & (s.truth.goal_index == hidden))
        g = np.array([b.dynamic_goal for b in beliefs])
        err = np.linalg.norm(g - goals[hidden], axis=1)
        assert np.median(err[dwell]) <= 0.03, (seed, np.median(err[dwell]))
        assert all(beliefs[i].goal_index == -1 for i in dwell)
        np.testing.assert_array_equal(beliefs[-1].goal, beliefs[-1].dynamic_goal)
        at_end.append(err[dwell[-1]])
    assert np.sum(np.array(at_end) <= 0.03) >= 8 and np.median(at_end) <= 0.02, at_end


# --------------------------------------------------------------------------- belief sanity
def _assert_finite(value, where):
    if hasattr(value, "parameter_vector"):
        _assert_finite(value.parameter_vector(), where)
    else:
        assert np.all(np.isfinite(np.asarray(value, dtype=float))), where


def test_beliefs_are_finite_and_consistent(sim):
    s = sim("two-goal", 2, duration=30.0)
    traj = s.trajectory
    k, d = traj.goals.shape
    for mode in ("nn", "det", "disc"):
        beliefs = _stream(traj, mode=mode, degree=2)
        assert len(beliefs) == traj.n_samples
        for i, b in enumerate(beliefs):
            assert b.t == traj.t[i] and b.n_samples == i + 1
            for name in ("goal", "dynamic_goal", "prediction", "settled_axes", "velocity", "jump"):
                assert getattr(b, name).shape == (d,), name
            assert b.goal_weights.shape == (k,) and b.jump.dtype == bool
            assert _drift(b).shape == (d, 6)
            _assert_finite([b.t, b.settled, b.horizon], "scalars")
            for name in ("goal", "dynamic_goal", "prediction", "settled_axes", "velocity", "goal_weights"):
                _assert_finite(getattr(b, name), name)
            _assert_finite(b.model, "model")
            _assert_finite(list(b.km), "km")
            assert abs(b.goal_weights.sum() - 1.0) <= 1e-12 and np.all(b.goal_weights >= 0)
            assert 0.0 <= b.settled <= 1.0 and np.all((b.settled_axes >= 0) & (b.settled_axes <= 1))
            if mode == "disc":
                near = np.linalg.norm(traj.goals - b.goal, axis=1)
                assert b.goal_index == (int(near.argmin()) if near.min() <= 0.05 else -1)
            else:
                np.testing.assert_array_equal(b.goal, traj.goals[b.goal_index])
            noise = b.model.terms(b.goal, b.goal)
            for v in (noise.diffusion, noise.jump_rate, noise.jump_var):
                assert np.all(v >= 0)
        terms = ["1", "x", "g_x", "x^2", "x g_x", "g_x^2"]  # pysindy's order, the axis's names
        assert beliefs[-1].model.drift_[0].term_names() == terms


def test_first_belief(sim):
    traj = sim("two-goal", 2, duration=30.0).trajectory
    x0 = traj.x[0]
    for mode in ("nn", "det", "disc"):
        b = OnlineInference(DT, traj.goals, mode).update(traj.t[0], x0)
        assert b.n_samples == 1 and b.t == traj.t[0]
        assert not b.jump.any() and not b.synchronous
        np.testing.assert_array_equal(b.dynamic_goal, x0)  # eq 13 starts at g_0 = X_0
        np.testing.assert_array_equal(b.prediction, x0)  # no drift fitted yet
        assert not _drift(b).any() and not any(np.any(v) for v in b.km)
        near = int(nearest_goal_index(x0[None], traj.goals)[0])
        if mode == "disc":
            np.testing.assert_array_equal(b.goal, x0)
        else:
            assert b.goal_index == near
        dist = np.linalg.norm(traj.goals - x0, axis=1)
        w = np.exp(-(dist - dist.min()) / 0.1)
        np.testing.assert_allclose(b.goal_weights, w / w.sum(), rtol=0, atol=1e-15)


def _beliefs_equal(a: Belief, b: Belief) -> bool:
    for name in Belief.__dataclass_fields__:
        u, v = getattr(a, name), getattr(b, name)
        if hasattr(u, "parameter_vector"):
            if u.casadi_structure() != v.casadi_structure() or not np.array_equal(
                u.parameter_vector(), v.parameter_vector()
            ):
                return False
        elif not np.array_equal(u, v):
            return False
    return True


def test_run_equals_update_and_reset_forgets(sim):
    """run(traj) is update one sample at a time, bitwise; a second run after the first (reset)
    gives the same; a rejected sample leaves the state untouched."""
    traj = sim("two-goal", 4, duration=15.0).trajectory
    oi = OnlineInference(DT, traj.goals, "det", degree=2)
    run = oi.run(traj)
    again = oi.run(traj)
    fresh = OnlineInference(DT, traj.goals, "det", degree=2)
    one_by_one = []
    for i, (t, x) in enumerate(zip(traj.t, traj.x, strict=True)):
        if i == 100:  # bad samples in between: refused, no trace
            for bad_t, bad_x in ((t, [np.nan, 0.0, 0.0]), (traj.t[i - 1], x), (t, x[:2])):
                with pytest.raises(PsychicError):
                    fresh.update(bad_t, bad_x)
        one_by_one.append(fresh.update(t, x))
    assert all(_beliefs_equal(a, b) for a, b in zip(run, one_by_one, strict=True))
    assert all(_beliefs_equal(a, b) for a, b in zip(run, again, strict=True))


# --------------------------------------------------------------------------- NLL baseline
def test_nll_online_gives_finite_predictions(sim):
    """model="nll": first fit after 20 samples (max(min_samples, 5 K + 1)), every 10 samples
    after; predictions finite throughout and equal to the refitted model's MAP prediction."""
    s = sim("two-goal", 0, duration=15.0)
    traj = s.trajectory
    oi = OnlineInference(DT, traj.goals, "det", model="nll")
    beliefs = oi.run(traj)
    first = next(i for i, b in enumerate(beliefs) if np.any(b.model.table_["theta"] != 0))
    assert first == 20
    k, d = traj.goals.shape
    for b in beliefs:
        assert np.all(np.isfinite(b.prediction))
        assert b.model.table_["theta"].shape == (k, d) and np.all(b.model.table_["diffusion"] > 0)
    last = beliefs[-1]
    np.testing.assert_allclose(
        last.prediction, oi._nll.model.predict(traj.x[-1][None], last.goal[None], DT)[0], rtol=0, atol=0
    )
    np.testing.assert_array_equal(np.array([b.prediction for b in beliefs[:first]]), traj.x[:first])


def test_nll_online_cold_refits_equal_an_offline_fit(sim):
    """nll_warm_start=False (the paper's refits from scratch): the last belief's parameters are
    bitwise those of NLLOperator(max_iter=nll_max_iter) on the same prefix."""
    traj = sim("two-goal", 0, duration=8.0).trajectory
    oi = OnlineInference(DT, traj.goals, "det", model="nll", nll_warm_start=False)
    last = oi.run(traj)[-1]
    n = oi._nll.n_buffered
    assert n == traj.n_samples  # 161 samples: the last refit saw them all
    ref = NLLOperator(max_iter=oi.nll_max_iter).fit(Trajectory(traj.t[:n], traj.x[:n], goals=traj.goals))
    for name, value in ref.params_.items():
        np.testing.assert_array_equal(last.model.table_[name], value)
    np.testing.assert_array_equal(last.prediction, ref.predict(traj.x[-1][None], last.goal[None], DT)[0])


@pytest.mark.slow
def test_nll_online_likelihood_is_close_to_a_cold_fit(sim):
    """Warm-started refits, with a cold fit beside them whenever the record doubles: on six 15 s
    two-goal records the last online model's log-likelihood is within 21 nats of a cold
    NLLOperator() fit on the same 301 samples (measured gaps +0.6, -7.3, -20.8, +2.9, -17.2, -0.9:
    at most 0.07 nats per step; twice better than the cold fit). The parameters themselves can
    differ by 20-45 % in theta where the likelihood is that flat, so they are not compared."""
    gaps = []
    for seed in range(6):
        traj = sim("two-goal", seed, duration=15.0).trajectory
        oi = OnlineInference(DT, traj.goals, "det", model="nll")
        oi.run(traj)
        n = oi._nll.n_buffered
        cold = NLLOperator().fit(Trajectory(traj.t[:n], traj.x[:n], goals=traj.goals))
        gaps.append(oi._nll.estimator.loglik_ - cold.loglik_)
    assert min(gaps) >= -25.0, gaps
    assert np.mean(gaps) >= -12.0, gaps


@pytest.mark.slow
def test_nll_warm_refits_take_fewer_iterations(sim):
    """Six 15 s records, every refit (29 each): warm-started EM 8.9 iterations on average, a
    cold NLLOperator() on the same prefix 13.9 (per record 6.0-12.5 vs 8.4-27.7; warm fewer on
    4 of 6 records). About 30 s."""
    warm, cold = [], []
    for seed in range(6):
        traj = sim("two-goal", seed, duration=15.0).trajectory
        oi = OnlineInference(DT, traj.goals, "det", model="nll")
        for i, (t, x) in enumerate(zip(traj.t, traj.x, strict=True)):
            oi.update(t, x)
            if i % oi.nll_refit_every == 0 and oi._nll.estimator is not None and oi._nll.n_buffered == i + 1:
                warm.append(oi._nll.estimator.n_iter_)
                prefix = Trajectory(traj.t[: i + 1], traj.x[: i + 1], goals=traj.goals)
                cold.append(NLLOperator().fit(prefix).n_iter_)
    assert len(warm) == 6 * 29
    assert np.mean(warm) < 0.8 * np.mean(cold), (np.mean(warm), np.mean(cold))
    assert max(warm) <= 20  # nll_max_iter caps each refit


# --------------------------------------------------------------------------- bad input
GOALS = np.array([[0.3, 0.0, 0.1], [0.0, 0.3, 0.1]])


@pytest.mark.parametrize(
    ("samples", "match"),
    [
        ([(1.0, [0, 0, 0]), (0.5, [0, 0, 0])], r"t: expected times to increase, got 0.5 after 1.0"),
        ([(1.0, [0, 0, 0]), (1.0, [0, 0, 0])], r"t: expected times to increase, got 1.0 after 1.0"),
        ([(np.nan, [0, 0, 0])], r"t: expected a finite time, got nan"),
        ([("soon", [0, 0, 0])], r"t: expected a time in seconds, got 'soon'"),
        ([(0.0, [0, np.nan, 0])], r"x: contains 1 non-finite value"),
        ([(0.0, [0, 0, 0]), (0.05, [0, np.inf, 0])], r"x: contains 1 non-finite value"),
        ([(0.0, [0, 0, 0]), (0.05, [0, 0])], r"x: expected shape \(3,\) like the first sample, got \(2,\)"),
        ([(0.0, [[0, 0, 0]])], r"x: expected a 1-D array"),
        ([(0.0, [0, 0])], r"x: expected 3 axes to match goals, got 2"),
    ],
)
def test_bad_samples_are_refused(samples, match):
    oi = OnlineInference(DT, GOALS, "det")
    with pytest.raises(PsychicError, match=match) as info:
        for t, x in samples:
            oi.update(t, x)
    assert isinstance(info.value, ValueError)


def test_sample_check_agrees_with_check_sample():
    """The update's cheap check of a second sample against check_sample, on arrays and other
    inputs in and out of the domain (NaN, inf, beyond 1e6 m, below 1e-30 m, -0.0, integer and
    big-endian arrays, lists, steps under 1 us, times beyond 1e12 s): the same array back, or the
    same error."""
    from psychic._validation import check_sample

    big = np.array([0.1, -0.2, 0.3], dtype=">f8")
    cases = [
        (0.05, np.array([0.1, -0.2, 0.3])), (0.05, np.array([0.0, -0.0, 1e6])),
        (0.05, np.array([1e-30, 0, 0])), (0.05, np.array([1e-31, 0, 0])),
        (0.05, np.array([1e6 * (1 + 1e-15), 0, 0])),
        (0.05, np.array([np.nan, 0, 0])), (0.05, np.array([0, -np.inf, 0])), (0.05, np.array([1, 2, 3])),
        (0.05, big), (0.05, [0.1, 0.2, 0.3]), (0.0 + 5e-7, np.zeros(3)), (1e12, np.zeros(3)),
        (2e12, np.zeros(3)), (0.05, np.zeros((1, 3))),
    ]  # fmt: skip
    for t, x in cases:
        oi = OnlineInference(DT, GOALS, "det")
        oi.update(0.0, np.zeros(3))
        try:
            expected = check_sample("x", x, t, 0.0)
        except PsychicError as exc:
            with pytest.raises(type(exc), match=re.escape(str(exc))):
                oi.update(t, x)
            continue
        oi.update(t, x)
        if expected is x:  # a float64 array: kept as it is, as check_sample keeps it
            assert oi._x is x
        assert oi._x.dtype == np.float64 and oi._x.tobytes() == expected.tobytes()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"goals": None, "mode": "det"}, r"goals: mode 'det' with model 'sindy' needs known goals"),
        ({"goals": None, "mode": "nn"}, r"goals: mode 'nn' with model 'sindy' needs known goals"),
        ({"goals": None, "mode": "disc", "model": "nll"}, r"goals: mode 'disc' with model 'nll' needs"),
        ({"goals": np.zeros((0, 3))}, r"goals: expected at least one known goal"),
        ({"mode": "bayes"}, r"mode: expected one of 'nn', 'det', 'disc'; got 'bayes'"),
        ({"model": "gp"}, r"model: expected one of 'sindy', 'nll'; got 'gp'"),
        ({"xi": (1.0, -1.0, 1.0, 1.0)}, r"xi: expected four non-negative weights"),
        ({"xi": (1.0, 1.0, 1.0)}, r"xi: expected shape"),
        ({"dt": 0.0}, r"dt: expected a finite positive number"),
        ({"degree": 0}, r"degree: expected an integer >= 1"),
        ({"horizon": -1.0}, r"horizon: expected a finite positive number"),
        ({"jump_window_steps": 5}, r"jump_window_steps: expected an integer >= 10"),
        ({"ssr": [("alpha", 1.0)]}, r"ssr: expected a dict of SSR arguments, got list"),
    ],
)
def test_bad_parameters_are_refused(kwargs, match):
    kw = {"dt": DT, "goals": GOALS, **kwargs}
    with pytest.raises(PsychicError, match=match):
        OnlineInference(kw.pop("dt"), kw.pop("goals"), **kw)


def test_run_needs_a_trajectory():
    with pytest.raises(PsychicError, match=r"traj: expected a psychic.Trajectory"):
        OnlineInference(DT, GOALS).run(np.zeros((10, 3)))


@pytest.mark.parametrize("ssr", [{"criteria": "nope"}, {"bogus": 1}, {"alpha": -1.0}, {"max_iter": 0}])
def test_bad_ssr_arguments_are_refused_at_construction(ssr):
    with pytest.raises(PsychicError, match="ssr"):
        OnlineInference(DT, GOALS, ssr=ssr)


# --------------------------------------------------------------------------- benchmark
def test_benchmark_smoke(capsys):
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "online.py"
    spec = importlib.util.spec_from_file_location("benchmark_online", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--smoke"])
    out = capsys.readouterr().out
    assert "numpy" in out and "CPUs" in out
    printed = [float(v) for v in re.findall(r"^ratio [^:]*: ([0-9.eE+-]+)", out, flags=re.M)]
    assert len(printed) == 2 and all(np.isfinite(v) and v > 0 for v in printed), out
    assert printed == pytest.approx([result["growth"], result["speedup"]], abs=0.051)  # as printed, to .1f
