"""psychic._ssr_scalar: the written-out three-term SSR is the general scalar SSR bit for bit, and
both agree with the numpy reference ``ssr_normal``."""

import numpy as np
import pytest

from psychic._ssr import polynomial_features, polynomial_powers, ssr_normal
from psychic._ssr_scalar import ssr_small, ssr_small3, ssr_small_fit


def _problem(rng, kind):
    """Normal equations of a degree-1 library ``1, x, u``: u continuous (kind 0) or with ``kind``
    distinct values (1: a constant goal, the columns 1 and u parallel), sparse truth, noise from
    1e-4 to 1."""
    n = int(rng.integers(4, 300))
    x = rng.uniform(-1.0, 1.0, n) * 10 ** rng.uniform(-3, 1) + rng.normal() * rng.integers(0, 2)
    u = rng.normal(size=n) if kind == 0 else rng.choice(rng.normal(size=kind), n)
    theta = polynomial_features(x, u, polynomial_powers(1))
    w = rng.normal(size=3) * (rng.random(3) < 0.6)
    y = theta @ w + rng.normal(scale=10 ** rng.uniform(-4, 0), size=n)
    return theta.T @ theta, theta.T @ y, float(y @ y), n


def test_ssr_small3_is_ssr_small_bitwise():
    """1500 problems x 3 alphas x alias x unbias x max_iter: wherever the written-out path
    answers, its coefficients have the same bits as the general scalar path's; it answers on
    every well-posed problem (continuous u, alpha > 0, max_iter >= 2) and declines only where
    the general path branches (max_iter 1; parallel columns, where a pivot or a zero decides)."""
    rng = np.random.default_rng(0)
    answered = {0: 0, "other": 0}
    declined = {0: 0, "other": 0}
    for trial in range(1500):
        kind = trial % 4
        gram, rhs, yy, _ = _problem(rng, kind)
        for alpha in (0.0, 1e-6, 1e-2):
            for alias in (True, False):
                for unbias in (True, False):
                    for max_iter in (1, 2, 20):
                        fast = ssr_small3(gram.tolist(), rhs.tolist(), yy, alpha, max_iter, alias, unbias)
                        if max_iter == 1:
                            assert fast is None
                            continue
                        key = 0 if kind == 0 and alpha > 0 else "other"
                        if fast is None:
                            declined[key] += 1
                            continue
                        answered[key] += 1
                        ref = ssr_small(gram, rhs, yy, alpha, max_iter, alias, unbias, True)
                        assert np.array(fast).tobytes() == np.array(ref).tobytes(), (trial, fast, ref)
    assert declined[0] == 0, declined
    assert answered["other"] > 3 * declined["other"], (answered, declined)


@pytest.mark.parametrize("kind", [0, 2, 3])
def test_ssr_small_fit_matches_ssr_normal(kind):
    """The scalar fit against the numpy reference on the same sums: the same support, and
    coefficients equal to 1e-9 of their scale (measured 1.8e-10 at most over these 300 problems, the
    columns ill-conditioned by offsets in x: numpy's LAPACK Cholesky rounds in another order)."""
    rng = np.random.default_rng(10 + kind)
    worst = 0.0
    for _ in range(300):
        gram, rhs, yy, n = _problem(rng, kind)
        ours = np.array(ssr_small_fit(gram.tolist(), rhs.tolist(), yy, alpha=1e-6, max_iter=20, alias=True,
                                      unbias=True))  # fmt: skip
        ref = ssr_normal(gram, rhs, yy, n)
        np.testing.assert_array_equal(ours != 0, ref != 0)
        worst = max(worst, float(np.max(np.abs(ours - ref)) / max(np.max(np.abs(ref)), 1e-300)))
    assert worst <= 1e-9, worst
