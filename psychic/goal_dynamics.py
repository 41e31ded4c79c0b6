"""The eq-13 weights fitted by SINDy on the goal dynamics (paper Table II).

:func:`fit_goal_dynamics` regresses the rate that would put the dynamic goal on a reference goal
track at the next sample on the four eq-13 terms along the dynamic goal's own path, with
pysindy's SSR, re-integrating the path with each new fit; it reports the reference's one-step
prediction RSS under equal and fitted weights.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ._validation import as_array
from .exceptions import InsufficientDataError, ValidationError
from .goal_motion import PROXIMITY
from .goals import DEFAULT_XI, goal_features, goal_inputs, integrate_goal
from .settle import SETTLE_WINDOW_S
from .trajectory import check_trajectory

__all__ = ["GoalDynamicsFit", "fit_goal_dynamics"]


class GoalDynamicsFit(NamedTuple):
    """SINDy fit of the eq-13 weights to reference goal tracks (paper Table II).

    ``xi`` (4,) as fitted (may hold negative entries), ``xi_used`` clipped at 0 (what a
    :class:`GoalTracker` accepts); ``rss_equal`` and ``rss_fitted`` the one-step prediction RSS
    (m²) of the reference track from the dynamic goal, with equal and with the fitted xi, summed
    over steps and axes of the ``test`` records; ``n_steps`` the steps scored; ``identified``
    (4,) which terms acted in the training records (the others keep their equal weight);
    ``n_iter`` the refits run.
    """

    xi: np.ndarray
    xi_used: np.ndarray
    rss_equal: float
    rss_fitted: float
    n_steps: int
    identified: np.ndarray
    n_iter: int


def fit_goal_dynamics(
    train: Any,
    test: Any = None,
    *,
    window_s: float = SETTLE_WINDOW_S,
    proximity: float = PROXIMITY,
    n_iter: int = 3,
    ssr: dict[str, Any] | None = None,
) -> GoalDynamicsFit:
    """Fit the eq-13 xi by SINDy to reference goal tracks; score one-step predictions (Table II).

    ``train`` and ``test`` are sequences of ``(trajectory, reference)`` pairs, ``reference``
    (T, D) the goal track the dynamic goal should follow (the intended goal in simulation, the
    labelled target on recorded data). The reference itself is piecewise constant, so its own
    derivative says nothing about eq 13 (the best fit would be ``xi = 0``); what is fitted is
    the goal dynamics along the dynamic goal's own path: with the features ``Θ`` of eq 13 at
    ``g_i`` (integrated with the current xi), the target is the rate that would put the dynamic
    goal on the reference at the next sample, ``(g*_{i+1} - g_i) / dt = Θ(g_i) xi``, pooled over
    axes and records and solved by pysindy's SSR (``ssr``: its arguments, default ``alpha=1e-6,
    normalize_columns=True``); the path is re-integrated with the new xi and the fit repeated
    ``n_iter`` times, from equal weights. The score is the same one-step error,
    ``sum |g_{i+1} - g*_{i+1}|²`` on the ``test`` records (``train`` by default).
    """
    import pysindy as ps

    from .jumps import JumpDetector

    def collect(pairs: Any, name: str) -> list:
        out = []
        for item in pairs:
            if not (isinstance(item, tuple) and len(item) == 2):
                raise ValidationError(f"{name}: expected (trajectory, reference goal track) pairs")
            traj = check_trajectory(item[0], min_samples=13, name=name)
            ref = as_array(name, item[1], shape=traj.x.shape)
            det = JumpDetector().fit(traj)
            out.append((goal_inputs(traj, window_s, det.jumps_, det.jump_std_), ref))
        if not out:
            raise InsufficientDataError(f"{name}: no records")
        return out

    n_iter = int(n_iter)
    if n_iter < 1:
        raise ValidationError(f"n_iter: expected a positive number of refits, got {n_iter}")
    train_in = collect(train, "train")
    test_in = train_in if test is None else collect(test, "test")
    kw = {"alpha": 1e-6, "normalize_columns": True, "criteria": "coefficient_value"}
    kw.update(ssr or {})
    xi = np.asarray(DEFAULT_XI, dtype=float).copy()
    identified = np.zeros(4, dtype=bool)
    for _ in range(n_iter):
        feats, targets = [], []
        for inp, ref in train_in:
            g = integrate_goal(inp, np.maximum(xi, 0.0), proximity)
            for i in range(inp.dt.shape[0]):
                s_i, x_i = inp.settled[i + 1], inp.x[i + 1]
                f = goal_features(g[i], x_i, inp.direction[i], s_i, inp.leap[i], inp.goals, proximity)
                feats.append(f)
                targets.append((ref[i + 1] - g[i]) / inp.dt[i])
        theta, y = np.vstack(feats), np.concatenate(targets)
        # A term that never acts in the training records (no detected jump: the leap column is
        # 0) is not identifiable; it keeps its equal weight and is marked.
        identified = np.any(theta != 0.0, axis=0)
        if not identified.any() or not np.any(y != 0.0):
            raise InsufficientDataError("train: the eq-13 terms or the targets vanish on these records")
        opt = ps.SSR(**kw).fit(theta[:, identified], y[:, None])
        xi = np.asarray(DEFAULT_XI, dtype=float).copy()
        xi[identified] = np.asarray(opt.coef_, dtype=float).reshape(-1)
    xi_used = np.maximum(xi, 0.0)

    def rss(w: np.ndarray) -> tuple[float, int]:
        total, n = 0.0, 0
        for inp, ref in test_in:
            g = integrate_goal(inp, w, proximity)
            total += float(np.sum((g[1:] - ref[1:]) ** 2))
            n += inp.dt.shape[0]
        return total, n

    rss_eq, n = rss(np.asarray(DEFAULT_XI, dtype=float))
    rss_fit, _ = rss(xi_used)
    return GoalDynamicsFit(xi, xi_used, rss_eq, rss_fit, n, identified, n_iter)
