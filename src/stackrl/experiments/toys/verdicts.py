"""What a trajectory did (convergence, best-response region, limit cycle), and the verdicts."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from stackrl.experiments.toys.model import BEST_RESPONSE, CONVERGED, CYCLE_RATIO, Toy


def _first_index(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _settle_time(inside: np.ndarray) -> int | None:
    """First ``t`` from which ``inside`` holds to the end of the run; ``None`` if not at the end."""
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return int(outside[-1] + 1) if outside.size else 0


def trajectory_metrics(toy: Toy, traj: np.ndarray) -> dict[str, Any]:
    """Convergence, excursion, best-response and cycle measures of one trajectory.

    * ``t_converged``: first ``t`` after which the distance stays below ``CONVERGED``.
    * ``peak_distance``: ``max_t`` distance (``inf`` if the run diverged).
    * ``gap``: ``|w - w*(θ)|``; ``t_enter_br`` first ``t`` with ``gap < BEST_RESPONSE``,
      ``gap_after_entry`` its maximum from then on, ``t_settle_br`` the first ``t`` after which
      it stays inside, ``peak_gap`` the maximum over the run.
    * ``cycle_ratio``: peak distance over the last quarter / over the third quarter (a limit
      cycle keeps it at 1; a decaying spiral with distance ``∝ 1/t`` gives 2/3);
      ``sign_changes``: of ``θ`` in the last quarter.
    """
    theta, w = traj[:, 0], traj[:, 1]
    finite = bool(np.all(np.isfinite(traj)))
    with np.errstate(all="ignore"):
        dist = toy.distance(theta, w)
        gap = np.abs(w - toy.best_response(theta))
    n = len(traj)
    out: dict[str, Any] = {"diverged": not finite, "d0": float(dist[0])}
    if not finite:
        out.update(
            final_distance=math.inf,
            peak_distance=math.inf,
            t_converged=None,
            peak_gap=math.inf,
            t_enter_br=None,
            gap_after_entry=math.inf,
            t_settle_br=None,
            final_gap=math.inf,
            cycle_ratio=math.nan,
            sign_changes=0,
        )
        return out
    t_enter = _first_index(gap < BEST_RESPONSE)
    q3, q4 = dist[n // 2 : 3 * n // 4], dist[3 * n // 4 :]
    last = theta[3 * n // 4 :]
    out.update(
        final_distance=float(dist[-1]),
        peak_distance=float(dist.max()),
        t_converged=_settle_time(dist < CONVERGED),
        peak_gap=float(gap.max()),
        t_enter_br=t_enter,
        gap_after_entry=float(gap[t_enter:].max()) if t_enter is not None else math.inf,
        t_settle_br=_settle_time(gap < BEST_RESPONSE),
        final_gap=float(gap[-1]),
        cycle_ratio=float(q4.max() / q3.max()) if q3.size and q3.max() > 0 else math.nan,
        sign_changes=int(np.sum(np.signbit(last[1:]) != np.signbit(last[:-1]))),
    )
    return out


def _speed_key(m: dict[str, Any]) -> tuple[int, float]:
    """Order runs by convergence: converged (by time) < not converged (by final distance) <
    diverged."""
    if m["diverged"]:
        return (2, 0.0)
    if m["t_converged"] is not None:
        return (0, float(m["t_converged"]))
    return (1, m["final_distance"])


def is_limit_cycle(m: dict[str, Any]) -> bool:
    """Non-decaying oscillation away from the optimum over the second half of the run."""
    return (
        not m["diverged"]
        and m["cycle_ratio"] >= CYCLE_RATIO
        and m["final_distance"] >= CONVERGED
        and m["sign_changes"] >= 2
    )


def _time_or_inf(m: dict[str, Any]) -> float:
    return math.inf if m["t_converged"] is None else float(m["t_converged"])


def claim_verdicts(example: int, metrics: dict[str, dict[str, Any]]) -> dict[str, bool]:
    """Verdicts of T1-T5 for one ``(A, B, λ)``, from :func:`trajectory_metrics` per method.

    * T1 (toy 1): DDPG and FSDDPG both converge (``t_converged``), each before SDDPG does
      (SDDPG may not converge at all).
    * T2 (toy 1): DDPG's peak distance is at least twice SDDPG's and FSDDPG's.
    * T3 (toy 2): DDPG is in a limit cycle (:func:`is_limit_cycle`).
    * T4 (toy 2): SDDPG and FSDDPG both converge, FSDDPG in fewer steps.
    * T5 (both): SDDPG enters the best-response region ``|w - w*(θ)| < BEST_RESPONSE`` and
      never leaves it; FSDDPG ends inside it (``t_settle_br``); DDPG's largest gap after its
      first entry (``inf`` if it never enters) exceeds both others'.
    """
    dd, sd, fs = metrics["ddpg"], metrics["sddpg"], metrics["fsddpg"]
    out: dict[str, bool] = {}
    if example == 1:
        t_dd, t_sd, t_fs = _time_or_inf(dd), _time_or_inf(sd), _time_or_inf(fs)
        out["T1"] = math.isfinite(t_dd) and math.isfinite(t_fs) and max(t_dd, t_fs) < t_sd
        others = max(sd["peak_distance"], fs["peak_distance"])
        out["T2"] = (not math.isinf(others)) and dd["peak_distance"] >= 2 * others
    else:
        out["T3"] = is_limit_cycle(dd)
        t_sd, t_fs = _time_or_inf(sd), _time_or_inf(fs)
        out["T4"] = math.isfinite(t_sd) and t_fs < t_sd
    sddpg_stays = sd["t_enter_br"] is not None and sd["gap_after_entry"] < BEST_RESPONSE
    fsddpg_returns = fs["t_settle_br"] is not None
    ddpg_far = dd["gap_after_entry"] > max(sd["gap_after_entry"], fs["gap_after_entry"])
    out["T5"] = sddpg_stays and fsddpg_returns and ddpg_far
    return out
