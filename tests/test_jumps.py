"""Jump detection against ground truth, the Q-ratio verdict, and the ECOD seam."""

import numpy as np
import pytest

from psychic import JumpDetector, NotFittedError, PsychicError, Trajectory, q_ratio
from psychic.jumps import jump_metrics

STEP_STD = 0.02 * np.sqrt(0.05)  # per-step diffusion standard deviation (sigma sqrt(dt))


def pooled_prf(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """Precision, recall and F1 from counts pooled over every record and axis."""
    return jump_metrics(pred, truth)[:3]


def detect_pooled(sim, k, seeds, theta=2.5):
    preds, truths, syncs, sync_truths = [], [], [], []
    for seed in seeds:
        s = sim("two-goal", seed, duration=30.0, jump_dist="fixed", jump_var=(k * STEP_STD) ** 2, theta=theta)
        det = JumpDetector().fit(s.trajectory)
        preds.append(det.jumps_)
        truths.append(s.truth.jumps)
        syncs.append(det.synchronous_)
        sync_truths.append(s.truth.synchronous)
    axis = pooled_prf(np.concatenate(preds), np.concatenate(truths))
    sync = pooled_prf(np.concatenate(syncs), np.concatenate(sync_truths))
    return axis, sync


@pytest.mark.parametrize(("k", "min_f1"), [(5, 0.90), (8, 0.95)])
def test_f1_on_two_goal_records_with_fast_reaching(sim, k, min_f1):
    """Three axes, theta = 2.5/s (peak hand speed ~1 m/s), 20 x 30 s records, jumps of k step stds.

    Measured: F1 0.931 at k = 5 and 0.970 at k = 8 (synchronous F1 0.986 at both).
    """
    (p, r, f1), (sp, sr, sf1) = detect_pooled(sim, k, range(20))
    assert f1 >= min_f1, (p, r, f1)
    assert sf1 >= 0.95, (sp, sr, sf1)


def _after_switches(truth, n_steps=2):
    """Steps (T-1,) that are among the first ``n_steps`` after a goal switch or the record start
    (with ``onset_s=0`` the drift switches on abruptly at both): scored neither way."""
    keep = np.ones(truth.goal_index.shape[0] - 1, dtype=bool)
    for i in np.concatenate([[0], np.flatnonzero(np.diff(truth.goal_index)) + 1]):
        keep[i : i + n_steps] = False
    return keep


def test_an_abrupt_drift_change_is_not_a_jump():
    """1-D rest, then at step 80 an abrupt reach at theta = 4/s (the drift jumps from 0 to 2.4
    m/s), and a 5-step-std jump at step 150. The centred detrend alone (side_z=0) flags steps
    80-83; with the side test only the first two steps of the kink (80, 81) and the jump remain."""
    rng = np.random.default_rng(0)
    n = 200
    x = np.zeros(n + 1)
    for i in range(n):
        drift = 4.0 * (0.6 - x[i]) if i >= 80 else 0.0
        x[i + 1] = x[i] + drift * 0.05 + STEP_STD * rng.standard_normal()
    x[151:] += 5 * STEP_STD
    other = np.concatenate([[0.0], np.cumsum(STEP_STD * rng.standard_normal(n))])
    traj = Trajectory(np.arange(n + 1) * 0.05, np.column_stack([x, other]))
    ours, centred = (JumpDetector(side_z=z).fit(traj).jumps_[:, 0] for z in (0.75, 0.0))
    assert ours[150] and centred[150]
    assert not ours[82:100].any(), np.flatnonzero(ours)
    assert centred[82:84].all(), np.flatnonzero(centred)  # the approach, flagged without the test
    assert ours[~np.isin(np.arange(n), [80, 81, 150])].sum() <= 1  # at most one Gaussian-tail flag


def _abrupt_f1(sim, theta, seeds, side_z=0.75):
    preds, truths = [], []
    for seed in seeds:
        s = sim(
            "two-goal", seed, duration=30.0, jump_dist="fixed", jump_var=(5 * STEP_STD) ** 2, theta=theta,
            onset_s=0.0,
        )  # fmt: skip
        keep = _after_switches(s.truth)
        preds.append(JumpDetector(side_z=side_z).fit(s.trajectory).jumps_[keep])
        truths.append(s.truth.jumps[keep])
    return pooled_prf(np.concatenate(preds), np.concatenate(truths))


def test_f1_with_abrupt_goal_switches(sim):
    """onset_s = 0 (the drift switches abruptly), theta = 4/s, 8 records of 30 s, jumps of 5
    step stds; flags in the first two steps after a switch (or the record start) not scored.
    Measured: F1 0.910 (P 0.924, R 0.897); without the side test 0.870 (P 0.844, R 0.897)."""
    p, r, f1 = _abrupt_f1(sim, 4.0, range(8))
    assert f1 >= 0.90 and p >= 0.90, (p, r, f1)
    p0, _, f1_0 = _abrupt_f1(sim, 4.0, range(8), side_z=0.0)
    assert f1 >= f1_0 + 0.03 and p >= p0 + 0.06, (f1, f1_0, p, p0)


@pytest.mark.slow
@pytest.mark.parametrize("theta", [2.0, 3.0, 4.0])
def test_f1_with_abrupt_goal_switches_20_records(sim, theta):
    """As above over 20 records per theta. Measured F1 0.927, 0.923, 0.920 at theta 2, 3, 4 /s
    (0.919, 0.896, 0.856 without the side test)."""
    p, r, f1 = _abrupt_f1(sim, theta, range(20))
    assert f1 >= 0.90, (theta, p, r, f1)


def test_fast_drift_is_not_mistaken_for_jumps(sim):
    """No jumps, fast reaches (theta = 4/s, peak ~2 m/s): false alarms at the Gaussian tail rate."""
    n_false, n_cells, n_naive = 0, 0, 0
    for seed in range(10):
        s = sim("two-goal", seed, duration=30.0, theta=4.0, jump_rate=0.0, sync_rate=0.0)
        det = JumpDetector().fit(s.trajectory)
        n_false += int(det.jumps_.sum())
        n_cells += det.jumps_.size
        # A plain z-score on raw increments flags the reach itself.
        d = s.trajectory.increments
        z = (d - d.mean(axis=0)) / d.std(axis=0)
        n_naive += int(np.sum(np.abs(z) > 3.25))
    # |z| > 3.25 for N(0, 1) is 1.2e-3 per cell; allow 2.5e-3.
    assert n_false / n_cells < 2.5e-3, n_false
    assert n_naive > 5 * max(n_false, 1), (n_naive, n_false)


def test_q_ratio_classifies_jumpy_and_diffusive(sim):
    jumpy = sim("tour", 21, duration=300.0, theta=1.0, jump_rate=0.8, jump_var=0.04**2)
    diffusive = sim("tour", 22, duration=300.0, theta=1.0, jump_rate=0.0, sync_rate=0.0)
    qj = q_ratio(jumpy.trajectory)
    qd = q_ratio(diffusive.trajectory)
    assert qj.verdict == ("jumpy",) * 3 and np.all(qj.slope < 0.4)
    # Diffusive: slope 1, plus a little from the detrending's own noise (measured 1.2-1.3).
    assert qd.verdict == ("diffusive",) * 3 and np.all((qd.slope > 0.9) & (qd.slope < 1.5))
    # Flat Q sits near the jump variance when jumps dominate: Q ~ sigma_b^2 at small lags.
    np.testing.assert_allclose(qj.q[0], 0.04**2, rtol=0.4)
    # Diffusive Q grows like sigma^2 tau: times the detrending's 1 + k / 2m (1.5 at the longest
    # lag) and a little drift leakage (measured 1.6-2.1 sigma^2 tau).
    ratio = qd.q[-1] / qd.tau[-1] / 0.02**2
    assert np.all((ratio > 1.2) & (ratio < 2.5)), ratio


def test_constant_record_has_no_jumps():
    t = np.arange(300) * 0.05
    det = JumpDetector().fit(Trajectory(t, np.full((300, 3), 0.25)))
    assert not det.jumps_.any() and not det.synchronous_.any()
    assert np.all(np.isfinite(det.z_)) and np.all(det.scores_ == 0)


def test_one_huge_jump_on_one_axis_is_found():
    """ECOD's joint score is bounded; a 100-sigma jump on one of three axes must still be flagged."""
    rng = np.random.default_rng(3)
    n = 400
    d = 0.02 * np.sqrt(0.05) * rng.standard_normal((n, 3))
    d[200, 1] += 100 * 0.02 * np.sqrt(0.05)
    x = np.concatenate([np.zeros((1, 3)), np.cumsum(d, axis=0)])
    det = JumpDetector().fit(Trajectory(np.arange(n + 1) * 0.05, x))
    assert det.jumps_[200, 1]
    assert not det.synchronous_[200]
    assert det.jumps_.sum() <= 3
    # The ECOD scores are the window's own tail surprise: bounded by log(window size).
    assert det.scores_.max() <= np.log(det.window_steps) + 1.0


def test_expected_rate_budget_caps_a_burst():
    """30 outliers packed in one window (every 4th step), where the fitted rate expects a few."""
    rng = np.random.default_rng(5)
    n = 4000
    d = STEP_STD * rng.standard_normal((n, 1))
    d[1000:1120:4, 0] += 10 * STEP_STD * rng.choice([-1.0, 1.0], 30)
    x = np.concatenate([np.zeros((1, 1)), np.cumsum(d, axis=0)])
    det = JumpDetector(window_steps=200).fit(Trajectory(np.arange(n + 1) * 0.05, x))
    lam = det.km_.global_.jump_rate[0]
    expected = lam * 10.0  # one 200-step window lasts 10 s
    budget = int(np.ceil(expected + 3.0 * np.sqrt(expected) + 1.0))
    in_window = int(det.jumps_[1000:1200, 0].sum())
    assert budget <= in_window <= budget + 1 < 30  # +1: ECOD ties the two tails at equal rank
    # Without the budget (budget_z huge) every outlier is found: the cap is the budget's doing.
    loose = JumpDetector(window_steps=200, budget_z=1e3).fit(Trajectory(np.arange(n + 1) * 0.05, x))
    assert loose.jumps_[1000:1120:4, 0].sum() >= 29


def test_irregular_sampling(sim):
    s = sim(
        "two-goal",
        31,
        duration=60.0,
        jump_dist="fixed",
        jump_var=(8 * STEP_STD) ** 2,
        dropout=0.1,
        jitter=0.2,
    )
    det = JumpDetector().fit(s.trajectory)
    p, r, f1 = pooled_prf(det.jumps_, s.truth.jumps)
    assert f1 > 0.85, (p, r, f1)


def test_bad_input_and_not_fitted():
    traj = Trajectory(np.arange(30.0), np.zeros((30, 1)))
    with pytest.raises(PsychicError, match="window_steps: expected an integer >= 10"):
        JumpDetector(window_steps=3).fit(traj)
    with pytest.raises(PsychicError, match="threshold: expected a finite positive number"):
        JumpDetector(threshold=-1.0).fit(traj)
    with pytest.raises(PsychicError, match="km: expected a KramersMoyal"):
        JumpDetector(km="fast").fit(traj)
    with pytest.raises(PsychicError, match="traj: needs at least 13 samples"):
        JumpDetector().fit(Trajectory(np.arange(5.0), np.zeros((5, 1))))
    with pytest.raises(NotFittedError):
        _ = JumpDetector().jump_times_
    with pytest.raises(PsychicError, match="lags: expected at least two distinct"):
        q_ratio(traj, lags=[1, 1])


# --------------------------------------------------------------------------- jump_metrics
def test_jump_metrics_counts_on_hand_built_flags():
    truth = np.zeros((10, 2), bool)
    truth[[1, 5, 8], 0] = True
    truth[[3], 1] = True
    pred = np.zeros((10, 2), bool)
    pred[[1, 6], 0] = True  # a hit at 1, a near miss at 6 (truth at 5)
    pred[[3, 9], 1] = True  # a hit at 3, a false alarm at 9
    m = jump_metrics(pred, truth)
    assert (m.tp, m.fp, m.fn) == (2, 2, 2)
    assert (m.precision, m.recall, m.f1) == (0.5, 0.5, 0.5)
    # One step of tolerance pairs 6 with 5; 9 stays a false alarm on axis 1 (axes are separate).
    m1 = jump_metrics(pred, truth, tolerance_steps=1)
    assert (m1.tp, m1.fp, m1.fn) == (3, 1, 1)
    assert m1.precision == 0.75 and m1.recall == 0.75 and m1.f1 == 0.75
    # Pairs are one to one: two flags around one jump count once.
    one = jump_metrics(np.array([0, 1, 0, 1, 0], bool), np.array([0, 0, 1, 0, 0], bool), tolerance_steps=1)
    assert (one.tp, one.fp, one.fn) == (1, 1, 0)
    assert one.f1 == 2 / 3
    # Greedy in time order is the largest pairing: flags 2, 4 with jumps 3, 5 at tolerance 1.
    two = jump_metrics(np.isin(np.arange(8), [2, 4]), np.isin(np.arange(8), [3, 5]), tolerance_steps=1)
    assert (two.tp, two.fp, two.fn) == (2, 0, 0)


def test_jump_metrics_edge_cases_and_pooling():
    none = np.zeros(6, bool)
    assert jump_metrics(none, none) == (0.0, 0.0, 0.0, 0, 0, 0)  # 0 / 0 is 0, never NaN
    m = jump_metrics(none, np.eye(6, dtype=bool)[2])
    assert (m.precision, m.recall, m.f1, m.fn) == (0.0, 0.0, 0.0, 1)
    # Integer 0/1 flags are accepted; pooling records is concatenation.
    a_p, a_t = np.array([1, 0, 1]), np.array([1, 1, 0])
    b_p, b_t = np.array([0, 1]), np.array([0, 1])
    pooled = jump_metrics(np.concatenate([a_p, b_p]), np.concatenate([a_t, b_t]))
    assert (pooled.tp, pooled.fp, pooled.fn) == (2, 1, 1)


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        (
            (np.zeros(3, bool), np.zeros(4, bool)),
            {},
            r"predicted, truth: shapes differ, \(3, 1\) and \(4, 1\)",
        ),
        ((np.zeros(3), np.zeros(3, bool)), {}, "predicted: expected a boolean array"),
        ((np.zeros(3, bool), np.full(3, 2)), {}, "truth: expected a boolean array"),
        ((np.zeros((2, 2, 2), bool), np.zeros((2, 2, 2), bool)), {}, "predicted: expected a 1-D"),
        (
            (np.zeros(3, bool), np.zeros(3, bool)),
            {"tolerance_steps": -1},
            "tolerance_steps: expected an integer >= 0",
        ),
    ],
)
def test_jump_metrics_bad_input(args, kwargs, match):
    with pytest.raises(PsychicError, match=match):
        jump_metrics(*args, **kwargs)
