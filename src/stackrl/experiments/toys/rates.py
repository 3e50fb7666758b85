"""Theorem 1's local rates at the optima (Sec. 5, App. D) and the rate observed in a run."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from stackrl.experiments.toys.model import METHODS, TOYS, Toy, simulate, step_map


def rate_analysis(
    toy: Toy,
    method: str,
    lr: float,
    critic_lr: float,
    damping: float,
    through_target: bool = False,
    point: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Local linearisation of the step map at ``point`` (default: the optimum).

    ``M = ∂(step map)/∂(θ, w)`` by ``jax.jacobian``; the paper's ``J_S = (I - M)/A`` (the
    Jacobian of ``ξ = [-D, τ ∂L/∂w]``, ``τ = B/A``), ``S = (J_S + J_Sᵀ)/2``; Theorem 1's
    ``v = λ_min(S)²``, ``ψ = λ_max(J_Sᵀ J_S)``, rate ``1 - v/(2ψ)`` (``O(rate^{T/2})``) at its
    step size ``α = √v/ψ``; the theorem assumes ``S`` positive definite (``theorem_applies``).
    ``ψ = 0`` (``J_S = 0``) leaves ``v/ψ`` as 0/0: reported as NaN.
    """
    with jax.enable_x64(True):
        x = jnp.asarray(toy.optimum if point is None else point, jnp.float64)

        def increment(s):
            return step_map(toy, s, method, lr, critic_lr, damping, through_target) - s

        # J_S from the increment, not from I - M: 1 - M[1, 1] = 2B·θ⁴ is below float64's
        # resolution near the toy-1 optimum.
        j_s = -np.asarray(jax.jacobian(increment)(x)) / lr
    m = np.eye(2) - lr * j_s
    if not np.all(np.isfinite(j_s)):  # λ = 0 exactly at θ = 0: K2 + λ = 0, a 0/0
        j_s = np.full((2, 2), np.nan)
        m = j_s
        eig_m, eig_s = np.full(2, np.nan + 0j), np.full(2, np.nan)
    else:
        eig_m = np.linalg.eigvals(m)
        eig_s = np.linalg.eigvalsh(0.5 * (j_s + j_s.T)) + 0.0
    psi = float(np.max(np.linalg.eigvalsh(j_s.T @ j_s))) if np.all(np.isfinite(j_s)) else np.nan
    v = float(eig_s.min() ** 2)
    with np.errstate(all="ignore"):
        rate = 1.0 - v / (2.0 * psi) if psi > 0 else math.nan
        alpha = math.sqrt(v) / psi if psi > 0 else math.nan
    eig_min = float(eig_s.min())
    return {
        "example": toy.example,
        "method": method,
        "target": "through" if through_target else "stop-gradient",
        "lr": lr,
        "critic_lr": critic_lr,
        "damping": damping,
        "theta": float(x[0]),
        "w": float(x[1]),
        "M": m.tolist(),
        "eig_M": [complex(e) for e in eig_m],
        "spectral_radius": float(np.max(np.abs(eig_m))),
        "J_S": j_s.tolist(),
        "eig_S": eig_s.tolist(),
        "theorem_applies": bool(eig_min > 0),
        "v": v,
        "psi": psi,
        "rate": rate,
        "alpha_theorem": alpha,
    }


def paper_appendix_d_example() -> dict[str, dict[str, float]]:
    """Theorem 1's constants from the matrices Appendix D prints for toy 1 (taken as given).

    ``Ĵ_S(θ*) = [[1, 0], [0, 0]]`` (SDDPG) and ``J_S(θ*) = [[-1, 0], [0, 0]]`` (FSDDPG).
    """
    out = {}
    for name, j_s in {
        "sddpg": [[1.0, 0.0], [0.0, 0.0]],
        "fsddpg": [[-1.0, 0.0], [0.0, 0.0]],
    }.items():
        j = np.asarray(j_s)
        eig_s = np.linalg.eigvalsh(0.5 * (j + j.T))
        v, psi = float(eig_s.min() ** 2), float(np.linalg.eigvalsh(j.T @ j).max())
        out[name] = {
            "lambda_min_S": float(eig_s.min()),
            "v": v,
            "psi": psi,
            "rate": 1 - v / (2 * psi),
            "S_positive_definite": bool(eig_s.min() > 0),
        }
    return out


def observed_rate(
    toy: Toy,
    method: str,
    lr: float,
    critic_lr: float,
    damping: float,
    through_target: bool = False,
    offset: float = 1e-2,
    steps: int = 500,
) -> float:
    """Per-step factor ``(d_T / d_0)^{1/T}`` of the distance from ``optimum + (offset, offset)``.

    Theorem 1's ``‖x_T - x*‖ ≤ r^{T/2} ‖x_0 - x*‖`` bounds this squared-distance factor by
    ``r = 1 - v/(2ψ)``; 1 means no decay (the toy-1 critic freezes once θ ≈ 0).
    """
    start = (toy.optimum[0] + offset, toy.optimum[1] + offset)
    traj = simulate(toy, method, steps, lr, critic_lr, damping, through_target, start)
    with np.errstate(all="ignore"):
        d = toy.distance(traj[:, 0], traj[:, 1])
        return float((d[-1] / d[0]) ** (1.0 / steps)) if np.isfinite(d[-1]) else math.inf


def rate_table(
    example: int,
    lr: float,
    critic_lr: float,
    damping: float,
    limit_points: Sequence[float] = (1e-1, 1e-2, 1e-3),
) -> list[dict[str, Any]]:
    """:func:`rate_analysis` for every method and target mode: at the optimum with ``damping``
    (with :func:`observed_rate`), and at ``θ = ε → 0`` on the best response ``w = w*(θ)`` with
    ``damping = 0``: the ``λ → 0`` limit, which does not commute with ``θ → 0``."""
    toy = TOYS[example]
    rows = []
    for tt in (False, True):
        for method in METHODS:
            if method == "ddpg" and tt:
                continue
            row = rate_analysis(toy, method, lr, critic_lr, damping, tt)
            obs = observed_rate(toy, method, lr, critic_lr, damping, tt)
            rows.append({**row, "where": "optimum", "observed_rate": obs})
            for eps in limit_points:
                point = (toy.optimum[0] + eps, float(toy.best_response(eps)))
                row = rate_analysis(toy, method, lr, critic_lr, 0.0, tt, point)
                rows.append({**row, "where": f"θ={eps:g}, w=w*(θ), λ=0", "observed_rate": None})
    return rows


def _fmt_complex(values: Sequence[complex]) -> str:
    parts = []
    for z in values:
        parts.append(f"{z.real:.6g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j")
    return "[" + ", ".join(parts) + "]"


def format_rate_rows(rows: list[dict[str, Any]]) -> str:
    """A plain-text table of :func:`rate_table` rows."""
    lines = [
        f"{'method':<7} {'target':<13} {'where':<24} {'eig(M)':<26} {'rho(M)':>8} "
        f"{'eig(S)':<24} {'S>0':<4} {'v':>9} {'psi':>9} {'1-v/2psi':>9} {'observed':>9}"
    ]
    for r in rows:
        eig_s = "[" + ", ".join(f"{e:.4g}" for e in r["eig_S"]) + "]"
        lines.append(
            f"{r['method']:<7} {r['target']:<13} {r['where']:<24} "
            f"{_fmt_complex(r['eig_M']):<26} {r['spectral_radius']:>8.5g} {eig_s:<24} "
            f"{'yes' if r['theorem_applies'] else 'no':<4} "
            f"{r['v']:>9.4g} {r['psi']:>9.4g} {r['rate']:>9.4g} "
            + (f"{r['observed_rate']:>9.5g}" if r.get("observed_rate") is not None else "")
        )
    return "\n".join(lines)
