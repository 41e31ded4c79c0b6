"""The streaming parts of OnlineInference against plain numpy references, bit for bit; the
belief's deferred fields against the values read at once.

The streaming settledness and jump test keep their per-axis state in Python floats and the
sorted windows find their MAD by bisection; the references below are the same rules written
with numpy arrays (np.median / np.partition, np.mean over the recent rows, np.sign, vector
arithmetic), as they were before. Python floats and numpy float64 do the same IEEE operations,
so the results must be equal, not merely close.
"""

from __future__ import annotations

import math
import pickle
from collections import deque

import numpy as np
import pytest
from scipy.special import chdtri

from psychic.jumps import jump_budget
from psychic.online import Belief, OnlineInference
from psychic.online_jumps import StreamingJumpTest
from psychic.online_km import km_summary
from psychic.settle import SettledScore, SortedWindow

_MAD = 1.482602218505602
DT = 0.05
JUMP_KW = dict(
    window_steps=200, threshold=3.25, budget_z=3.0, sync_alpha=1e-3, sync_z=2.0, prior_jump_rate=0.3,
    prior_time=5.0, min_window_steps=20, detrend_steps=10,
)  # fmt: skip


def np_median_mad(values: list[float]) -> tuple[float, float]:
    a = np.sort(np.asarray(values))
    n = a.size
    med = 0.5 * (a[(n - 1) // 2] + a[n // 2])
    part = np.partition(np.abs(a - med), ((n - 1) // 2, n // 2))
    return float(med), _MAD * 0.5 * float(part[(n - 1) // 2] + part[n // 2])


class NumpySettled:
    """SettledScore's rule on numpy vectors (windowed velocity SNR, calm medians and MADs)."""

    def __init__(self, d: int, window_s: float = 0.5, mad_floor: float = 0.05, history: int = 400):
        self.d, self.window_s, self.mad_floor = d, window_s, mad_floor
        self.null_d = float(np.sqrt(chdtri(d, 0.05)))
        self.null_1 = float(np.sqrt(chdtri(1, 0.05)))
        self.steps: deque = deque()
        self.sum, self.sum2 = np.zeros(d), np.zeros(d)
        self.calm = deque(maxlen=history)
        self.calm_axes = [deque(maxlen=history) for _ in range(d)]
        self.last = None

    def mad(self, store, fallback):
        if len(store) < 5:
            return max(self.mad_floor * max(fallback, 1e-12), 1e-12)
        med, mad = np_median_mad(list(store))
        return max(mad, self.mad_floor * max(med, 1e-12), 1e-12)

    def update(self, t, x):
        last, self.last = self.last, (t, x)
        if last is None:
            return 1.0, np.ones(self.d), np.zeros(self.d), np.zeros(self.d)
        v = (x - last[1]) / (t - last[0])
        self.steps.append((t, v))
        self.sum += v
        self.sum2 += v * v
        while len(self.steps) > 3 and self.steps[0][0] <= t - self.window_s + 1e-9:
            _, old = self.steps.popleft()
            self.sum -= old
            self.sum2 -= old * old
        n = len(self.steps)
        mean = self.sum / n
        var = np.maximum(self.sum2 / n - mean**2, 0.0)
        speed, spread = np.linalg.norm(mean, axis=-1), np.sqrt(var.sum(axis=-1) / self.d)
        tiny = 1e-12 + 1e-9 * np.max(spread, initial=0.0)
        r, r_axes = float(speed / (spread + tiny)), np.abs(mean) / (np.sqrt(var) + tiny)
        s_of = lambda r, null, mad: 0.5 * (1.0 + math.erf((null + 2.0 * mad - r) / (math.sqrt(2.0) * mad)))  # noqa: E731
        null95, null1 = self.null_d / math.sqrt(n), self.null_1 / math.sqrt(n)
        if r <= null95:
            self.calm.append(r)
        s = s_of(r, null95, self.mad(self.calm, r))
        s_axes = np.empty(self.d)
        for k, store in enumerate(self.calm_axes):
            if r_axes[k] <= null1:
                store.append(float(r_axes[k]))
            s_axes[k] = s_of(r_axes[k], null1, self.mad(store, float(r_axes[k])))
        speed = math.sqrt(float(mean @ mean))
        return s, s_axes, (mean / speed if speed > 0 else np.zeros(self.d)), mean


class NumpyJumps:
    """StreamingJumpTest's rule on numpy vectors."""

    def __init__(self, d: int, **kw):
        self.kw, self.d = kw, d
        self.chi = float(chdtri(d, kw["sync_alpha"])) if d >= 2 else np.inf
        self.windows = [deque(maxlen=kw["window_steps"]) for _ in range(d)]
        self.recent: deque = deque(maxlen=kw["detrend_steps"])
        self.flagged = None
        self.n_jumps, self.calm_time, self.elapsed = np.zeros(d), np.zeros(d), 0.0

    def flags(self, e, dt):
        kw, u = self.kw, e / np.sqrt(dt)
        z, in_budget = np.zeros(self.d), np.zeros(self.d, dtype=bool)
        rate = (self.n_jumps + kw["prior_jump_rate"] * kw["prior_time"]) / (self.elapsed + kw["prior_time"])
        for a, w in enumerate(self.windows):
            w.append(float(u[a]))
            if len(w) < kw["min_window_steps"]:
                continue
            med, mad = np_median_mad(list(w))
            z[a] = (u[a] - med) / max(mad, 1e-12 * (abs(med) + 1.0), 1e-300)
            srt = np.sort(np.asarray(w))
            tail = min(np.sum(srt <= u[a]), np.sum(srt >= u[a]))
            in_budget[a] = 2 * tail - 1 <= jump_budget(rate[a] * dt * len(w), kw["budget_z"])
        jump = in_budget & (np.abs(z) > kw["threshold"])
        if self.d < 2:
            return jump, False, z
        sync = bool(jump.all() or (np.sum(z**2) > self.chi and np.all(np.abs(z) >= kw["sync_z"])))
        return (np.ones(self.d, dtype=bool) if sync else jump), sync, z

    def update(self, d, dt):
        local = np.mean(self.recent, axis=0) if len(self.recent) >= 3 else np.zeros_like(d)
        e = d - local * dt
        jump, sync, z = self.flags(e, dt)
        if self.flagged is not None:
            flagged, sign, velocity = self.flagged
            kink = flagged & (jump | (np.abs(z) > self.kw["threshold"])) & (np.sign(z) == sign)
            if kink.any():
                restart = 0.5 * (velocity + d / dt)
                for k, v in enumerate(self.recent):
                    self.recent[k] = np.where(kink, restart, v)
                jump = jump & ~kink
                sync = sync and bool(jump.all())
        self.flagged = (jump, np.sign(z), d / dt) if jump.any() else None
        self.recent.append(np.where(jump, local, d / dt))
        self.elapsed += dt
        self.calm_time += np.where(jump, 0.0, dt)
        self.n_jumps += jump
        return e, jump, sync


@pytest.fixture(scope="module", params=[1, 3, 9])
def record(sim, request):
    """Change of mind with jumps, hesitations and an irregular clock, on 1, 3 or 9 axes (numpy
    sums eight or more values pairwise: the float code must follow it there too)."""
    traj = sim("change-of-mind", 7, duration=40.0).trajectory
    rng = np.random.default_rng(7)
    t = traj.t + rng.uniform(-0.01, 0.01, traj.t.size) * (np.arange(traj.t.size) > 0)
    x = {1: traj.x[:, :1], 3: traj.x, 9: np.hstack([traj.x, 0.7 * traj.x[:, ::-1] + 0.01, traj.x**2])}
    return np.sort(t), x[request.param]


def test_settledness_equals_the_numpy_rule(record):
    t, x = record
    fast, ref = SettledScore(x.shape[1]), NumpySettled(x.shape[1])
    for ti, xi in zip(t, x, strict=True):
        s, axes, direction, velocity = fast.update(float(ti), xi)
        s_r, axes_r, direction_r, velocity_r = ref.update(float(ti), xi)
        assert s == s_r
        for a, b in ((axes, axes_r), (direction, direction_r), (velocity, velocity_r)):
            assert np.array_equal(a, b)


def test_jump_test_equals_the_numpy_rule(record):
    t, x = record
    fast, ref = StreamingJumpTest(x.shape[1], **JUMP_KW), NumpyJumps(x.shape[1], **JUMP_KW)
    flagged = 0
    for dt, d in zip(np.diff(t), np.diff(x, axis=0), strict=True):
        e, jump, sync = fast.update(d, float(dt))
        e_r, jump_r, sync_r = ref.update(d, float(dt))
        assert np.array_equal(e, e_r) and np.array_equal(jump, jump_r) and sync == sync_r
        flagged += int(jump.any())
    assert flagged >= 5  # the record has jumps, so the flagged paths (kinks, restarts) ran
    assert np.array_equal(fast.n_jumps, ref.n_jumps) and np.array_equal(fast.calm_time, ref.calm_time)
    assert fast.elapsed == ref.elapsed


def test_jump_test_restarts_a_partly_filled_drift_window(sim):
    """A long detrend window (60 steps) and jumps flagged from the 5th residual on: drift
    restarts happen before the window is full, and the kept steps are replaced, not added to."""
    kw = {**JUMP_KW, "detrend_steps": 60, "min_window_steps": 5}
    traj = sim("change-of-mind", 19, duration=40.0).trajectory
    fast, ref = StreamingJumpTest(3, **kw), NumpyJumps(3, **kw)
    early = 0
    for dt, d in zip(np.diff(traj.t), np.diff(traj.x, axis=0), strict=True):
        partial, flagged = len(ref.recent) < 60, ref.flagged is not None
        e, jump, sync = fast.update(d, float(dt))
        e_r, jump_r, sync_r = ref.update(d, float(dt))
        assert np.array_equal(e, e_r) and np.array_equal(jump, jump_r) and sync == sync_r
        early += partial and flagged
    assert early >= 3


@pytest.mark.parametrize("kind", ["normal", "ties", "rounded"])
def test_sorted_window_median_mad_equals_numpy(kind):
    """Bisection over the two sorted runs of deviations picks np.partition's values, also with
    ties and repeated values, while the window fills and while it slides."""
    rng = np.random.default_rng(3)
    draw = {
        "normal": lambda n: rng.normal(size=n),
        "ties": lambda n: rng.integers(-3, 4, size=n).astype(float),
        "rounded": lambda n: np.round(rng.normal(size=n), 1),
    }[kind]
    w, kept = SortedWindow(50), deque(maxlen=50)
    for v in draw(400).tolist():
        w.push(v)
        kept.append(v)
        assert w.median_mad() == np_median_mad(list(kept))


def test_sorted_window_mad_from_any_guess():
    """The MAD search starts from the last window's answer: from any other guess (random, or far
    off after the values shift by a thousand spreads) it selects np.partition's values."""
    rng = np.random.default_rng(4)
    shifted = [rng.normal(size=300), 1e3 + rng.normal(size=300), np.round(rng.normal(size=200))]
    values = np.concatenate(shifted)
    w, kept = SortedWindow(120), deque(maxlen=120)
    for i, v in enumerate(values.tolist()):
        w.push(v)
        kept.append(v)
        if i % 3:
            w._hint = int(rng.integers(-5, 130))
        assert w.median_mad() == np_median_mad(list(kept))


def test_deferred_fields_hold_the_values_of_their_update(sim):
    """km, model and prediction are computed when first read: read at once after each update
    or only after the whole stream (refits in between), or after a pickle round trip of an
    unread belief, they are the same bits; km is km_summary of km_moments and the windowed
    moments of StreamingKM at that sample."""
    traj = sim("change-of-mind", 5, duration=15.0).trajectory
    oi = OnlineInference(DT, traj.goals, "det", refit_every=3)
    eager, windows = [], []
    for t, x in zip(traj.t, traj.x, strict=True):
        b = oi.update(t, x)
        eager.append((b.km, b.model, b.prediction))
        windows.append(oi._km.summary())
    late = oi.run(traj)
    shipped = pickle.loads(pickle.dumps(oi.run(traj)[-60:]))
    assert all("_lazy" not in vars(b) for b in shipped)
    for (km, model, prediction), window, b in zip(eager, windows, late, strict=True):
        assert all(np.array_equal(u, v) for u, v in zip(km, b.km, strict=True))
        assert all(np.array_equal(u, v) for u, v in zip(window, b.km, strict=True))
        assert np.array_equal(model.parameter_vector(), b.model.parameter_vector())
        assert np.array_equal(prediction, b.prediction)
        assert b.model is b.model  # computed once, then kept
    for b, s in zip(late[-60:], shipped, strict=True):
        for name in Belief.__dataclass_fields__:
            u, v = getattr(b, name), getattr(s, name)
            if name == "model":
                assert np.array_equal(u.parameter_vector(), v.parameter_vector())
            elif name != "km":
                assert np.array_equal(u, v), name
        assert all(np.array_equal(u, v) for u, v in zip(km_summary(s.km_moments, 3), s.km, strict=True))
    assert late[0].km_moments is None and not any(np.any(v) for v in late[0].km)


def test_residual_power_equals_the_sum_over_the_steps(sim):
    """The dt²-weighted running sums (the calm-only steps take a shortcut that leaves the jump
    sums alone) give the current fit's residual power: sum over steps of dt² (y - θ·w)², split
    by the jump flags, as summed directly over the kept steps."""
    traj = sim("change-of-mind", 5, duration=20.0).trajectory
    oi = OnlineInference(DT, traj.goals, "det", refit_every=1)
    rows, ys, dts, jumps = [], [], [], []
    for i, (t, x) in enumerate(zip(traj.t, traj.x, strict=True)):
        theta = None if i == 0 else oi._theta
        b = oi.update(t, x)
        if theta is not None:
            dt = t - traj.t[i - 1]
            rows.append(theta)
            ys.append((x - traj.x[i - 1]) / dt)
            dts.append(dt)
            jumps.append(b.jump)
    theta, y, dt, jump = np.array(rows), np.array(ys), np.array(dts), np.array(jumps)
    assert jump.any() and (~jump).any()
    e2 = (dt[:, None] * (y - np.einsum("tap,ap->ta", theta, oi._sindy.coef))) ** 2
    calm, jumped = oi._sindy.residual_power()
    np.testing.assert_allclose(calm, np.where(~jump, e2, 0.0).sum(axis=0), rtol=1e-9)
    np.testing.assert_allclose(jumped, np.where(jump, e2, 0.0).sum(axis=0), rtol=1e-9)


def test_residual_power_floats_are_the_numpy_expression(sim):
    """The residual power's elementwise tail in Python floats against the numpy expression
    max(yy - 2 w·r + wᵀGw, 0) on the same sums, after every update of a stream with jumps: the
    same bits."""
    traj = sim("change-of-mind", 5, duration=20.0).trajectory
    oi = OnlineInference(DT, traj.goals, "det")
    for t, x in zip(traj.t, traj.x, strict=True):
        oi.update(t, x)
        sd = oi._sindy
        w = sd.coef
        fit = np.einsum("ap,kap->ka", w, sd._res_rhs)
        quad = np.einsum("ap,kapq,aq->ka", w, sd._res_gram, w)
        ref = np.maximum(sd._res_yy - 2.0 * fit + quad, 0.0)
        assert np.array(sd.residual_power_floats()).tobytes() == ref.tobytes()
    assert oi._jumps.n_jumps.sum() > 0


def test_degree1_snapshots_take_one_exact_propagation_step(sim):
    """A degree-1 snapshot's drift is linear in x: its propagated transition is one exponential
    step (linear_drift), the 40-substep integration's moments to rounding; degree 2 keeps 40."""
    traj = sim("two-goal", 6, duration=15.0).trajectory
    assert OnlineInference(DT, traj.goals, "det", degree=2).run(traj)[-1].model.linear_drift is False
    k = traj.goals.shape[0]
    starts, horizons = np.tile(traj.x[0], (k, 1)), np.linspace(0.5, 2.0, k)
    for b in OnlineInference(DT, traj.goals, "det").run(traj)[100::100]:
        assert b.model.linear_drift is True
        fast = b.model.transition(starts, traj.goals, horizons, "propagated")
        b.model.linear_drift = False
        slow = b.model.transition(starts, traj.goals, horizons, "propagated")
        for u, v in zip(fast, slow, strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-300)
