"""Statistics for the retrospective study (paper Tables I–III): geometric means, ANOVA, Tukey HSD.

Input is a long-format table, one row per (trajectory, strategy), with a positive response such as
``rss`` and factor columns (``model``, ``goal``, ``task``, ``mode``). Rows are treated as independent
observations, as in the paper. Responses are analysed on the log scale by default, so differences of
means are log-ratios and summaries are geometric means.

All functions raise :class:`~psychic.exceptions.ValidationError` for a missing column, a non-finite
response (or a non-positive one on the log scale), a factor with missing values or fewer than 2 levels,
and :class:`~psychic.exceptions.InsufficientDataError` for a group with fewer than 2 observations.
pandas, scipy.stats and statsmodels are imported inside the functions: ``import psychic`` stays light.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ._validation import as_array, as_fraction
from .exceptions import InsufficientDataError, ValidationError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["geometric_summary", "mean_summary", "to_markdown", "tukey_hsd", "two_way_anova"]


def _columns(df: pd.DataFrame, name: str, cols: str | Sequence[str]) -> list[str]:
    """``cols`` as a list of distinct, existing column names of ``df``."""
    import pandas as pd

    if not isinstance(df, pd.DataFrame):
        raise ValidationError(f"df: expected a pandas DataFrame, got {type(df).__name__}")
    out = [cols] if isinstance(cols, str) else list(cols)
    missing = [c for c in out if c not in df.columns]
    if missing:
        raise ValidationError(f"{name}: column(s) {missing} not in df; columns are {list(df.columns)}")
    if len(set(out)) != len(out):
        raise ValidationError(f"{name}: columns must be distinct, got {out}")
    return out


def _response(df: pd.DataFrame, value: str, log: bool) -> np.ndarray:
    """The ``value`` column as finite floats, log-transformed (and so checked positive) if ``log``."""
    (col,) = _columns(df, "value", [value])
    y = as_array(f"value ({col!r})", df[col].to_numpy(), ndim=1)
    if y.size < 2:
        raise InsufficientDataError(f"df: needs at least 2 rows, got {y.size}")
    if log and np.any(y <= 0):
        bad = int(np.flatnonzero(y <= 0)[0])
        raise ValidationError(
            f"value ({col!r}): log=True needs positive values, got {y[bad]} at position {bad}"
        )
    # Sums of n squared deviations (each below (2 max|y|)²) must stay finite in float64.
    limit, top = np.sqrt(np.finfo(float).max / (4 * y.size)), float(np.max(np.abs(y)))
    if not log and top > limit:
        raise ValidationError(
            f"value ({col!r}): |values| up to {top:.3g} overflow; rescale below {limit:.3g}"
        )
    return np.log(y) if log else y


def _labels(df: pd.DataFrame, name: str, cols: list[str], value: str) -> pd.Series:
    """One string label per row from the factor columns ``cols`` (joined by "/"), >= 2 levels."""
    if value in cols:
        raise ValidationError(f"{name}: the response column {value!r} cannot also be a factor")
    if df[cols].isna().to_numpy().any():
        raise ValidationError(f"{name}: column(s) {cols} contain missing values")
    labels = df[cols].astype(str).agg("/".join, axis=1)
    if labels.nunique() < 2:
        raise ValidationError(f"{name}: needs at least 2 levels, got {sorted(labels.unique())} in {cols}")
    return labels


def _check_groups(name: str, y: np.ndarray, labels: pd.Series, what: str, cells: list | None = None) -> None:
    """Every group (of ``cells``, if given) has >= 2 observations; the error variance is positive."""
    import pandas as pd

    grouped = pd.Series(y).groupby(labels.to_numpy(), sort=True)
    counts = grouped.size() if cells is None else grouped.size().reindex(cells, fill_value=0)
    if (counts < 2).any():
        small = counts[counts < 2].to_dict()
        raise InsufficientDataError(f"{name}: every {what} needs at least 2 observations, got {small}")
    # Below the smallest normal float the pooled variance is zero or has no precision left.
    if not np.sum((y - grouped.transform("mean").to_numpy()) ** 2) > np.finfo(float).tiny:
        raise ValidationError(f"{name}: the variance within each {what} is zero (or underflows float64)")


def geometric_summary(
    df: pd.DataFrame, value: str, by: str | Sequence[str], *, level: float = 0.95
) -> pd.DataFrame:
    """Geometric mean of ``value`` per group, with a t confidence interval (paper Tables I–II).

    With ``z = log v`` over the ``n`` rows of a group, the interval is
    ``exp(mean(z) ± t_{(1+level)/2, n-1} · sd(z) / sqrt(n))`` (``sd`` with ``ddof=1``).

    Parameters
    ----------
    df : pandas.DataFrame
        Long-format table, one row per observation.
    value : str
        Column of strictly positive, finite responses (e.g. ``"rss"``).
    by : str or sequence of str
        Grouping columns; an empty sequence summarises all rows as one group.
    level : float, default 0.95
        Confidence level, in (0, 1).

    Returns
    -------
    pandas.DataFrame
        Columns ``*by``, ``n``, ``geomean``, ``ci_low``, ``ci_high``; one row per observed group,
        sorted by ``by``.
    """
    res, mean, half = _t_intervals(df, value, by, level, log=True, centre="geomean")
    with np.errstate(over="ignore"):
        res["geomean"], res["ci_low"], res["ci_high"] = np.exp(mean), np.exp(mean - half), np.exp(mean + half)
    if not np.isfinite(res["ci_high"]).all():
        raise ValidationError(f"value ({value!r}): a CI bound overflows float64; rescale the values:\n{res}")
    return res


def mean_summary(
    df: pd.DataFrame, value: str, by: str | Sequence[str], *, level: float = 0.95
) -> pd.DataFrame:
    """Arithmetic mean of ``value`` per group with a t confidence interval (for responses that
    may be zero, where a geometric mean is undefined).

    The interval is ``mean ± t_{(1+level)/2, n-1} · sd / sqrt(n)`` (``sd`` with ``ddof=1``).
    Returns the columns of :func:`geometric_summary` with ``mean`` in place of ``geomean``.
    """
    res, mean, half = _t_intervals(df, value, by, level, log=False, centre="mean")
    res["mean"], res["ci_low"], res["ci_high"] = mean, mean - half, mean + half
    return res


def _t_intervals(
    df: pd.DataFrame, value: str, by: str | Sequence[str], level: float, *, log: bool, centre: str
) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """Per group of ``by``: the frame of group keys with ``n``, the mean of the (log) response and
    the half-width of its t interval at ``level``."""
    import pandas as pd
    from scipy import stats

    cols = _columns(df, "by", by)
    level = as_fraction("level", level, open_low=True, open_high=True)
    y = _response(df, value, log=log)
    if value in cols or {"n", centre, "ci_low", "ci_high"} & set(cols):
        raise ValidationError(f"by: {cols} must not contain {value!r} or an output column name")
    if df[cols].isna().to_numpy().any():
        raise ValidationError(f"by: column(s) {cols} contain missing values")
    keys = [df[c].reset_index(drop=True) for c in cols] or [np.zeros(len(y))]
    out = pd.Series(y).groupby(keys, sort=True, observed=True).agg(["size", "mean", "std"])
    if (out["size"] < 2).any():
        small = out.index[out["size"] < 2].tolist()
        raise InsufficientDataError(f"by: every group needs at least 2 rows for a CI, got n=1 for {small}")
    n, mean = out["size"].to_numpy(), out["mean"].to_numpy()
    half = stats.t.ppf(0.5 + level / 2, n - 1) * out["std"].to_numpy() / np.sqrt(n)
    res = out.index.to_frame(index=False).set_axis(cols, axis=1) if cols else pd.DataFrame(index=range(1))
    res["n"] = n.astype(int)
    return res, mean, half


def two_way_anova(
    df: pd.DataFrame, value: str, factor_a: str, factor_b: str, *, log: bool = True
) -> pd.DataFrame:
    """Two-way ANOVA with interaction of (log) ``value`` on ``factor_a × factor_b`` (paper Table III).

    Fits ``y ~ C(a) * C(b)`` by OLS (statsmodels) and reports type-II sums of squares; for a balanced
    design they equal the classical decomposition. Every cell ``(a, b)`` needs >= 2 observations
    (an empty cell would make the model rank-deficient).

    Parameters
    ----------
    df : pandas.DataFrame
        Long-format table, one row per observation.
    value : str
        Response column; must be positive when ``log``.
    factor_a, factor_b : str
        Factor columns (any names: they are copied to formula-safe names internally).
    log : bool, default True
        Analyse ``log(value)``.

    Returns
    -------
    pandas.DataFrame
        Index ``term`` with rows ``factor_a``, ``factor_b``, ``"factor_a:factor_b"`` and ``"residual"``;
        columns ``df`` (int), ``sum_sq``, ``mean_sq``, ``F``, ``p``. ``F`` and ``p`` are NaN on the
        ``residual`` row only, where they are undefined.
    """
    import pandas as pd
    import statsmodels.formula.api as smf
    from statsmodels.stats.anova import anova_lm

    (a,), (b,) = _columns(df, "factor_a", [factor_a]), _columns(df, "factor_b", [factor_b])
    if a == b:
        raise ValidationError(f"factor_b: must differ from factor_a, both are {a!r}")
    y = _response(df, value, log)
    la, lb = _labels(df, "factor_a", [a], value), _labels(df, "factor_b", [b], value)
    cells = [f"{i} × {j}" for i in sorted(la.unique()) for j in sorted(lb.unique())]
    _check_groups("factor_a, factor_b", y, la + " × " + lb, f"cell ({a} × {b})", cells)
    # Integer codes under safe names: any column name works and unused categories cannot enter.
    data = pd.DataFrame({"y": y, "a": pd.factorize(la)[0], "b": pd.factorize(lb)[0]})
    table = anova_lm(smf.ols("y ~ C(a) * C(b)", data=data).fit(), typ=2)
    terms = pd.Index([a, b, f"{a}:{b}", "residual"], name="term")
    table = table.loc[["C(a)", "C(b)", "C(a):C(b)", "Residual"]].set_axis(terms)
    out = pd.DataFrame({"df": np.rint(table["df"]).astype(int), "sum_sq": table["sum_sq"]})
    out["mean_sq"], out["F"], out["p"] = table["sum_sq"] / table["df"], table["F"], table["PR(>F)"]
    if not np.all(np.isfinite(out.iloc[:3].to_numpy(dtype=float))):
        raise ValidationError(f"value ({value!r}): the ANOVA is degenerate (non-finite F or p):\n{out}")
    return out


def tukey_hsd(
    df: pd.DataFrame, value: str, group: str | Sequence[str], *, log: bool = True, alpha: float = 0.05
) -> pd.DataFrame:
    """Tukey's HSD (Tukey–Kramer for unequal sizes) over the levels of ``group`` (paper Table III).

    Parameters
    ----------
    df : pandas.DataFrame
        Long-format table, one row per observation.
    value : str
        Response column; must be positive when ``log``.
    group : str or sequence of str
        Column, or columns joined into one label per row (``["model", "goal"]`` → ``"SINDy/det"``).
        Every level needs >= 2 observations.
    log : bool, default True
        Compare means of ``log(value)``.
    alpha : float, default 0.05
        Family-wise error rate, in (0, 1); the intervals have level ``1 - alpha``.

    Returns
    -------
    pandas.DataFrame
        One row per pair of levels (labels sorted, ``group1 < group2``): ``group1``, ``group2``,
        ``meandiff`` = mean(group2) − mean(group1) (log scale if ``log``), ``ratio`` = ``exp(meandiff)``
        = geomean(group2) / geomean(group1) (only when ``log``; ``exp`` of ``ci_low``, ``ci_high``
        is its interval), ``p_adj``, ``ci_low``, ``ci_high`` (scale of ``meandiff``), ``reject``.
    """
    import pandas as pd
    from statsmodels.stats.multicomp import pairwise_tukeyhsd

    cols = _columns(df, "group", group)
    alpha = as_fraction("alpha", alpha, open_low=True, open_high=True)
    y = _response(df, value, log)
    labels = _labels(df, "group", cols, value)
    _check_groups("group", y, labels, what="level")
    res = pairwise_tukeyhsd(y, labels.to_numpy(), alpha=alpha)
    names = np.asarray(res.groupsunique).astype(str)
    i, j = np.triu_indices(len(names), 1)  # statsmodels' pair order: (0, 1), (0, 2), ..., (1, 2), ...
    out = pd.DataFrame({"group1": names[i], "group2": names[j], "meandiff": np.asarray(res.meandiffs)})
    if log:
        with np.errstate(over="ignore"):  # an overflowing ratio is caught below
            out["ratio"] = np.exp(out["meandiff"])
    out["p_adj"] = np.asarray(res.pvalues, dtype=float)
    out["ci_low"], out["ci_high"] = np.asarray(res.confint, dtype=float).T
    out["reject"] = np.asarray(res.reject, dtype=bool)
    if not np.all(np.isfinite(out.select_dtypes("float").to_numpy())):
        raise ValidationError(f"value ({value!r}): Tukey HSD is degenerate (non-finite results):\n{out}")
    return out


def _cell(v: object, floatfmt: str) -> str:
    import pandas as pd

    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if v is None or (pd.api.types.is_scalar(v) and pd.isna(v)):
        return ""
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return format(float(v), floatfmt)
    return str(v).replace("|", "\\|").replace("\n", " ")


def to_markdown(df: pd.DataFrame, *, floatfmt: str = ".4g") -> str:
    """A GitHub Markdown pipe table of ``df``, without the optional ``tabulate`` dependency.

    Parameters
    ----------
    df : pandas.DataFrame
        Table to render. The index is printed (as leading columns) only if it is named.
    floatfmt : str, default ".4g"
        Format spec for floats; integers print exactly, booleans as "yes"/"no", missing values as
        empty cells, and "|" in text is escaped. Numeric columns are right-aligned, others left.

    Returns
    -------
    str
        Header, alignment rule and one line per row, cells padded to the column width; no trailing
        newline.
    """
    import pandas as pd

    if not isinstance(df, pd.DataFrame):
        raise ValidationError(f"df: expected a pandas DataFrame, got {type(df).__name__}")
    try:
        format(1.5, floatfmt)
    except (TypeError, ValueError):
        raise ValidationError(f"floatfmt: not a float format spec, got {floatfmt!r}") from None
    if any(name is not None for name in df.index.names):
        df = df.reset_index()
    table, rule = [[] for _ in range(len(df) + 1)], []
    for k in range(df.shape[1]):
        col = df.iloc[:, k]
        cells = [_cell(df.columns[k], floatfmt), *(_cell(v, floatfmt) for v in col)]
        width = max(3, *map(len, cells))
        right = pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col)
        rule.append("-" * (width + 1) + ":" if right else ":" + "-" * (width + 1))
        for row, c in zip(table, cells, strict=True):
            row.append(c.rjust(width) if right else c.ljust(width))
    lines = ["| " + " | ".join(row) + " |" for row in table]
    return "\n".join([lines[0], "|" + "|".join(rule) + "|", *lines[1:]])
