"""The figures: each is drawn on small inputs, decoded and checked, and the numbers it draws are checked.

Pixel sizes are exact: ``_save`` writes at 120 dpi without a tight bounding box, so a figure of
W x H inches is 120 W x 120 H pixels.
"""

import os

import numpy as np
import pytest
from scipy import stats

from psychic import PsychicError, plots
from psychic.density import log_mixture
from psychic.linear import LinearOperator
from psychic.reachability import reachability

os.environ.setdefault("MPLBACKEND", "Agg")

THETA, SIGMA2, LAM, SIGMA_B2 = 2.5, 4e-4, 0.4, 9e-4  # the simulator's defaults (jump rate 0.3 + sync 0.1)
DPI = 120
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def model3():
    return LinearOperator(
        {"theta": [THETA] * 3, "diffusion": [SIGMA2] * 3, "jump_rate": [LAM] * 3, "jump_var": [SIGMA_B2] * 3}
    )


@pytest.fixture(scope="module")
def model1():
    # fig_density draws a 1-D density: it needs a one-axis model.
    return LinearOperator({"theta": THETA, "diffusion": SIGMA2, "jump_rate": LAM, "jump_var": SIGMA_B2})


@pytest.fixture(scope="module")
def reach3(model3):
    x_s = np.array([0.0, 0.0, 0.25])
    goals = np.array([[0.3, 0.25, 0.05], [-0.25, -0.2, 0.12], [0.1, -0.3, 0.2]])
    lo = np.minimum(goals.min(axis=0), x_s) - 0.1
    hi = np.maximum(goals.max(axis=0), x_s) + 0.1
    grid = [np.linspace(lo[k], hi[k], 20) for k in range(3)]
    return x_s, goals, grid, reachability(model3, x_s, goals, [0.5, 1.0, 2.0], grid, form="propagated")


def _png(path, size_in):
    """Decode ``path``, check it is a non-blank PNG of ``size_in`` inches; return RGB (H, W, 3)."""
    import matplotlib.image as mpimg

    assert path.exists()
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(path)[..., :3]
    assert img.shape[:2] == (round(DPI * size_in[1]), round(DPI * size_in[0]))
    assert float(img.std()) > 0.05  # a blank (all-white) figure has 0
    return img


def _red_pixels(img):
    """Pixels drawn in pure matplotlib red ("r"): the jump and goal markers."""
    return int(((img[..., 0] > 0.9) & (img[..., 1] < 0.15) & (img[..., 2] < 0.15)).sum())


# ------------------------------------------------------------------------------------- Fig 2
def _density_range(x_s, goals):
    """The abscissa fig_density draws on (its default span)."""
    width = 1.5 * float(np.ptp(np.append(goals, x_s))) + 0.1
    return np.linspace(min(goals.min(), x_s) - width / 3, max(goals.max(), x_s) + width / 3, 800)


@pytest.mark.parametrize("form", ["paper", "propagated"])
def test_fig_density_draws_normalised_densities(tmp_path, model1, form):
    x_s, goals, tau = 0.0, np.array([-0.3, 0.4]), 0.5
    out = plots.fig_density(model1, x_s, goals, tau, tmp_path / f"density_{form}.png", form=form)
    _png(out, (6.4, 3.6))

    xs = _density_range(x_s, goals)
    lam_tau = LAM * tau
    decay = np.exp(-THETA * tau)
    total = np.zeros_like(xs)
    for g in goals:
        tr = model1.transition(np.array([[x_s]]), np.array([[g]]), tau, form)
        p = np.exp(log_mixture(xs, *(a[0, 0] for a in tr)))
        total += p / goals.size
        # each goal's curve is a density: unit mass on the plotted range, mean where the drift says
        assert np.trapezoid(p, xs) == pytest.approx(1.0, abs=1e-6)
        mean = np.trapezoid(xs * p, xs)
        if form == "paper":  # eq 3: drift held at x_s over tau (overshoots: theta tau = 1.25)
            assert mean == pytest.approx(x_s + THETA * (g - x_s) * tau, abs=1e-6)
            # against the closed form: a Poisson sum of Gaussians, by scipy
            ref = sum(
                stats.poisson.pmf(k, lam_tau)
                * stats.norm.pdf(xs, x_s + THETA * (g - x_s) * tau, np.sqrt(SIGMA2 * tau + k * SIGMA_B2))
                for k in range(40)
            )
            np.testing.assert_allclose(p, ref, rtol=1e-9, atol=1e-12)
        else:  # exact Ornstein-Uhlenbeck moments of the linear drift; jumps attenuated by the flow
            assert mean == pytest.approx(g + (x_s - g) * decay, abs=1e-6)
            np.testing.assert_allclose(tr.mean[0, 0], g + (x_s - g) * decay, rtol=1e-12)
            np.testing.assert_allclose(tr.var[0, 0], SIGMA2 * (1 - decay**2) / (2 * THETA), rtol=1e-12)
            np.testing.assert_allclose(
                tr.jump_var[0, 0], SIGMA_B2 * (1 - decay**2) / (2 * THETA * tau), rtol=1e-12
            )
    # the dashed equal-weight mixture is a density too
    assert np.trapezoid(total, xs) == pytest.approx(1.0, abs=1e-6)


# ------------------------------------------------------------------------------------- Fig 3
def test_fig_trajectory_panels_and_jump_markers(tmp_path, sim):
    s = sim("two-goal", 3)
    traj, truth = s.trajectory, s.truth
    assert truth.jumps.any()
    with_jumps = _png(
        plots.fig_trajectory(traj, tmp_path / "traj.png", jumps=truth.jumps, goal=truth.goal), (7.0, 6.0)
    )
    plain = _png(plots.fig_trajectory(traj, tmp_path / "plain.png"), (7.0, 6.0))
    # the red triangles are the jumps: present with jumps=, absent without
    assert _red_pixels(with_jumps) > 50
    assert _red_pixels(plain) == 0
    # one panel per axis: a one-axis record gives a 1.8 + 0.6 inch tall figure
    one = sim("two-goal", 3, n_axes=1).trajectory
    _png(plots.fig_trajectory(one, tmp_path / "one.png"), (7.0, 2.4))


def test_fig_trajectory_rejects_a_goal_track_of_the_wrong_shape(tmp_path, sim):
    traj = sim("two-goal", 3).trajectory
    with pytest.raises(ValueError, match="goal"):
        plots.fig_trajectory(traj, tmp_path / "bad.png", goal=traj.x[:-1])


# ------------------------------------------------------------------------------------- Fig 5
def test_fig_reach_horizons_one_panel_per_goal(tmp_path, model3, sim):
    traj = sim("two-goal", 3).trajectory
    horizons = np.linspace(0.1, 2.0, 12)
    for k in (1, 2, 3):
        out = plots.fig_reach_horizons(
            model3, traj.x[0], traj.goals[:k], tmp_path / f"h{k}.png", horizons=horizons, n_points=80
        )
        img = _png(out, (3.4 * k, 3.4))
        assert img.shape[1] == k * img.shape[0]  # k square panels side by side


# ------------------------------------------------------------------------------------- Fig 7
def test_fig_prediction_band_has_its_stated_coverage(tmp_path, model3, sim):
    # onset=0, no hesitations: the drift is exactly theta (g - x), so model3 is the generating model
    s = sim("two-goal", 3, onset_s=0.0, hesitation_rate=0.0)
    traj, truth = s.trajectory, s.truth
    _png(plots.fig_prediction(traj, model3, truth.goal, tmp_path / "pred.png"), (7.0, 3.4))
    _png(plots.fig_prediction(traj, model3, truth.goal, tmp_path / "pred_y.png", axis=1), (7.0, 3.4))

    # The band the figure draws: MAP +- 2 sd of the full one-step mixture. Its probability under
    # the mixture is sum_k Pois(k) P(|N(0, var + k jump_var)| <= 2 sd); the observed share of
    # the next positions inside it must match within 4 binomial standard errors.
    x0, g0, tau = traj.x[:-1], truth.goal[:-1], traj.dt
    pred = model3.predict(x0, g0, tau)
    tr = model3.transition(x0, g0, tau)
    sd = np.sqrt(tr.var + tr.n_jumps * (tr.jump_var + tr.jump_mean**2))
    np.testing.assert_allclose(pred, x0 + THETA * (g0 - x0) * tau[:, None], rtol=1e-12)
    inside = np.abs(traj.x[1:] - pred) <= 2 * sd
    ks = np.arange(30).reshape(-1, 1, 1)
    expected = float(
        (
            stats.poisson.pmf(ks, tr.n_jumps)
            * (2 * stats.norm.cdf(2 * sd / np.sqrt(tr.var + ks * tr.jump_var)) - 1)
        )
        .sum(axis=0)
        .mean()
    )
    assert 0.96 < expected < 0.99  # heavier tails than a Gaussian: more than 95 % within 2 sd
    se = np.sqrt(expected * (1 - expected) / inside.size)
    assert abs(inside.mean() - expected) < 4 * se


# ------------------------------------------------------------------------------------- Fig 8
def test_fig_reach_slices_one_panel_per_horizon(tmp_path, reach3):
    x_s, goals, _, reach = reach3
    out = plots.fig_reach_slices(
        reach, tmp_path / "slices.png", axis=2, value=float(x_s[2]), x_s=x_s, goals=goals
    )
    with_goals = _png(out, (3.3 * 3, 3.3))
    assert with_goals.shape[1] == 3 * with_goals.shape[0]
    assert _red_pixels(with_goals) > 20  # the goals' red stars
    bare = _png(plots.fig_reach_slices(reach, tmp_path / "bare.png", axis=0), (3.3 * 3, 3.3))
    assert _red_pixels(bare) == 0
    # max_panels caps the number of horizons shown
    _png(plots.fig_reach_slices(reach, tmp_path / "two.png", max_panels=2), (3.3 * 2, 3.3))

    # The drawn planes are per-horizon densities: each normalises to one on the grid. With
    # theta = 2.5 /s the hand has not reached any goal after 0.5 s (e^-1.25 = 29 % of the distance
    # still to go, ~1 cm sd) but has settled on them after 2 s (e^-5), so the 90 % region
    # holds no goal at the first horizon and every goal at the last.
    for h in reach.horizons:
        assert float(reach.density(h).sum()) == pytest.approx(1.0, rel=1e-12)
    assert not np.any(reach.contains(goals, 0.9, horizon=0.5))
    assert np.all(reach.contains(goals, 0.9, horizon=2.0))


def test_fig_reach_slices_single_horizon_and_wrong_dimension(tmp_path, model3, reach3):
    x_s, goals, grid, _ = reach3
    one = reachability(model3, x_s, goals, [1.0], grid, form="propagated", keep_per_horizon=False)
    _png(plots.fig_reach_slices(one, tmp_path / "one.png"), (3.3, 3.3))
    flat = reachability(LinearOperator({"theta": [THETA] * 2}), x_s[:2], goals[:, :2], [1.0], grid[:2])
    with pytest.raises(PsychicError, match="3-D"):
        plots.fig_reach_slices(flat, tmp_path / "flat.png")
    assert not (tmp_path / "flat.png").exists()
