"""The one seam to pyod's ECOD.

pyod's ``ECOD.decision_function`` re-ranks the test points together with the training set and
its labels use a fixed contamination; we use neither. We fit one window at a time and read the
training scores (``decision_scores_``), the window's own empirical-CDF tail surprise, per axis
(one 1-D fit each) and jointly (one D-dimensional fit).
"""

from __future__ import annotations

import warnings

import numpy as np


def ecod_window_scores(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ECOD tail surprise of each row of ``z`` (n, D) within the window.

    Returns per-axis scores (n, D) and the joint score (n,). A score ``s`` means the point's
    empirical tail probability within the window is about ``exp(-s)``; it is bounded by
    ``log(n)``, so it ranks points but cannot by itself say whether any is a jump.
    """
    from pyod.models.ecod import ECOD  # heavy (imports matplotlib): only when detecting

    n, dim = z.shape
    per_axis = np.zeros((n, dim))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in range(dim):
            col = z[:, k : k + 1]
            if np.ptp(col) == 0:
                continue  # a constant column has no outliers (ECOD would tie every point)
            per_axis[:, k] = ECOD().fit(col).decision_scores_
        if dim == 1:
            joint = per_axis[:, 0].copy()
        else:
            live = np.ptp(z, axis=0) > 0
            joint = ECOD().fit(z[:, live]).decision_scores_ if live.any() else np.zeros(n)
    return per_axis, np.asarray(joint, dtype=float)
