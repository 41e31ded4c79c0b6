"""The operator protocol: rollouts and propagated transitions against the exact OU answer."""

import numpy as np
import pytest

from psychic import LinearOperator, PsychicError


@pytest.fixture
def ou():
    return LinearOperator(
        {"theta": [2.5, 1.0], "diffusion": [4e-4, 1e-3], "jump_rate": [0.4, 0.0], "jump_var": [9e-4, 0.0]}
    )


def test_rollout_is_the_exact_ou_moments(ou):
    """Mean g + (x0 - g) e^{-theta t}; var (sigma^2 + lambda sigma_b^2)(1 - e^{-2 theta t}) / (2 theta)."""
    x0, g = np.array([0.0, 0.2]), np.array([0.3, -0.1])
    r = ou.rollout(x0, g, n_steps=40, dt=0.05)
    theta = np.array([2.5, 1.0])
    q = np.array([4e-4 + 0.4 * 9e-4, 1e-3])
    t = r.t[:, None]
    np.testing.assert_allclose(r.mean, g + (x0 - g) * np.exp(-theta * t), rtol=0, atol=1e-14)
    np.testing.assert_allclose(r.var, q * (1 - np.exp(-2 * theta * t)) / (2 * theta), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(r.t, np.arange(41) * 0.05)


def test_rollout_with_a_goal_sequence_and_jump_mean():
    m = LinearOperator(
        {"theta": [2.0], "diffusion": [1e-4], "jump_rate": [1.0], "jump_var": [1e-4], "jump_mean": [0.01]}
    )
    goals = np.r_[np.full(10, 0.3), np.full(10, -0.2)][:, None]
    r = m.rollout(np.array([0.0]), goals, n_steps=20, dt=0.05)
    # Mean follows dm/dt = theta (g - m) + lambda mu_b exactly, piecewise in the goal.
    m_ref, decay = 0.0, np.exp(-2.0 * 0.05)
    for i in range(20):
        target = goals[i, 0] + 1.0 * 0.01 / 2.0
        m_ref = target + (m_ref - target) * decay
        assert abs(r.mean[i + 1, 0] - m_ref) < 1e-14


def test_propagated_transition_equals_rollout_moments(ou):
    x0, g = np.array([0.05, 0.0]), np.array([0.3, -0.2])
    tau = 1.3
    tr = ou.transition(x0, g, tau, "propagated")
    r = ou.rollout(x0, g, n_steps=13, dt=0.1)
    np.testing.assert_allclose(tr.mean[0] + tr.n_jumps[0] * tr.jump_mean[0], r.mean[-1], atol=1e-14)
    np.testing.assert_allclose(tr.var[0] + tr.n_jumps[0] * tr.jump_var[0], r.var[-1], rtol=1e-12)


def test_nonlinear_path_converges_to_the_linear_answer(ou):
    """The generic (sub-stepped) propagation agrees with the exact one-step linear answer."""

    class Generic(LinearOperator):
        linear_drift = False

    gen = Generic(
        {"theta": [2.5, 1.0], "diffusion": [4e-4, 1e-3], "jump_rate": [0.4, 0.0], "jump_var": [9e-4, 0.0]}
    )
    x0, g = np.array([[0.05, 0.0]]), np.array([[0.3, -0.2]])
    for tau in (0.3, 2.0):
        a, b = ou.transition(x0, g, tau, "propagated"), gen.transition(x0, g, tau, "propagated", n_sub=40)
        for u, v in zip(a, b, strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-7, atol=1e-15)


def test_protocol_validation(ou):
    with pytest.raises(PsychicError, match="x: expected 2 columns"):
        ou.drift(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(PsychicError, match="g: expected 3 rows"):
        ou.drift(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(PsychicError, match="form: expected one of 'paper', 'propagated'"):
        ou.predict(np.zeros(2), np.zeros(2), 0.5, form="held")
    with pytest.raises(PsychicError, match=r"g: expected shape \(2,\) or \(5, 2\)"):
        ou.rollout(np.zeros(2), np.zeros((4, 2)), n_steps=5, dt=0.05)
    with pytest.raises(PsychicError, match="x_s: contains 1 non-finite"):
        ou.logpdf(np.zeros(2), np.array([np.nan, 0.0]), np.zeros(2), 0.5)
