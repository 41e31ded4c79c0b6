"""A plain-text report of a Kramers-Moyal fit and the jumps detected on a record (``psychic km``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .jumps import JumpDetector
    from .kramers_moyal import KramersMoyal
    from .trajectory import Trajectory

__all__ = ["km_report"]


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def km_report(traj: Trajectory, km: KramersMoyal, det: JumpDetector) -> str:
    """The text report of ``psychic km``: whole-record eq 4-9 estimates per axis, the jump events
    (the first 40), and the Q-ratio verdict of the fitted detector ``det`` (whose ``km_`` is ``km``)."""
    g = km.global_
    lines = [
        f"{traj.name or 'trajectory'}: {traj.n_samples} samples over {traj.duration:.2f} s "
        f"(median dt {np.median(traj.dt) * 1e3:.1f} ms), {traj.n_axes} axes",
        "",
        "Whole-record jump-drift-diffusion estimate (finite-dt corrected, eq 4-9):",
        f"  {'axis':<6}{'sigma^2 [m^2/s]':>17}{'lambda [1/s]':>14}{'sigma_b [m]':>13}"
        f"{'M1 [m/s]':>11}{'M2 [m^2/s]':>13}{'Q slope':>9}  verdict",
    ]
    for k, ax in enumerate(traj.axes):
        lines.append(
            f"  {ax:<6}{_fmt(g.diffusion[k]):>17}{_fmt(g.jump_rate[k]):>14}"
            f"{_fmt(float(np.sqrt(g.jump_var[k]))):>13}{_fmt(g.m1[k]):>11}{_fmt(g.m2[k]):>13}"
            f"{det.q_ratio_.slope[k]:>9.2f}  {det.verdict_[k]}"
        )
    any_jump = np.any(det.jumps_, axis=1)
    idx = np.flatnonzero(any_jump)
    lines += ["", f"Jump events: {idx.size} steps ({int(det.synchronous_.sum())} synchronous on all axes)"]
    for i in idx[:40]:
        axes = ",".join(a for a, j in zip(traj.axes, det.jumps_[i], strict=True) if j)
        size = np.linalg.norm(km.residuals_[i][det.jumps_[i]])
        tag = " sync" if det.synchronous_[i] else ""
        lines.append(f"  t={km.t_[i]:8.3f} s  axes {axes:<7} |d|={size * 100:.1f} cm{tag}")
    if idx.size > 40:
        lines.append(f"  ... {idx.size - 40} more")
    overall = "jumpy" if det.verdict_.count("jumpy") * 2 > len(det.verdict_) else "diffusive"
    lines += ["", f"Verdict (Q-ratio over lags 1-5): {overall} operator"]
    return "\n".join(lines)
