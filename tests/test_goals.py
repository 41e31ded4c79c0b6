"""Goal tracker (work in progress for the goal-inference issue): the properties that hold today."""

import numpy as np
import pytest

from psychic import PsychicError, Trajectory, simulate_operator
from psychic.goals import GoalTracker, settledness


def test_disc_discovers_an_unlisted_settled_goal():
    """Pick at A, place at B with B left out of the known goals: one discovered goal, within 3 cm of B."""
    for seed in range(10):
        s = simulate_operator("two-goal", rng=seed, duration=15.0)
        hidden = s.truth.params["goal_sequence"][1]
        goals = s.trajectory.goals
        traj = Trajectory(s.trajectory.t, s.trajectory.x, goals=np.delete(goals, hidden, axis=0))
        gt = GoalTracker("disc").fit(traj)
        assert gt.discovered_.shape == (1, 3), gt.discovered_
        assert np.linalg.norm(gt.discovered_[0] - goals[hidden]) < 0.03
        # The settled stay at the listed goal A is not "discovered".
        assert (
            np.min(np.linalg.norm(gt.discovered_ - goals[s.truth.params["goal_sequence"][0]], axis=1)) > 0.1
        )


def test_settledness_separates_dwelling_from_reaching():
    """10 tours of 60 s: 83-94 % of dwelling samples settled, 63-69 % of reaching ones moving."""
    for seed in range(5):
        s = simulate_operator("tour", rng=seed, duration=60.0)
        S = settledness(s.trajectory)
        tr = s.truth
        assert np.all((S >= 0) & (S <= 1))
        reaching = ~tr.dwelling & ~tr.hesitating & (np.linalg.norm(s.trajectory.x - tr.goal, axis=1) > 0.08)
        assert np.mean(S[tr.dwelling] > 0.5) > 0.8
        assert np.mean(S[reaching] < 0.5) > 0.6


def test_nn_and_det_return_known_goals():
    s = simulate_operator("two-goal", rng=3, duration=15.0)
    for mode in ("nn", "det"):
        gt = GoalTracker(mode).fit(s.trajectory)
        assert set(np.unique(gt.goal_index_)) <= {0, 1, 2}
        np.testing.assert_array_equal(gt.goal_, s.trajectory.goals[gt.goal_index_])
        assert gt.accuracy(s.truth.goal_index) > 0.85


def test_bad_input():
    s = simulate_operator("two-goal", rng=3, duration=15.0)
    bare = Trajectory(s.trajectory.t, s.trajectory.x)
    with pytest.raises(PsychicError, match="needs known goals"):
        GoalTracker("det").fit(bare)
    with pytest.raises(PsychicError, match="mode: expected one of 'nn', 'det', 'disc'"):
        GoalTracker("bayes").fit(s.trajectory)
    with pytest.raises(PsychicError, match="xi: expected four non-negative"):
        GoalTracker(xi=(1.0, -1.0, 1.0, 1.0)).fit(s.trajectory)
    assert GoalTracker("disc").fit(bare).goal_index_.min() == -1
