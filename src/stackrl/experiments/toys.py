"""The scalar toy examples of Sec. 6.1 (Fig. 1, Fig. 7) and the rate example of Appendix D.

Both toys have a scalar actor ``θ`` and a scalar critic ``w``; the policy is ``π_θ(s) = θ`` and
the reward is ``r(θ) = -θ²``, so ``Q^π = -θ²`` (Sec. 6.1):

* toy 1: ``Q_w(s, a) = w a²``, ``J = wθ²``, ``L = (wθ² + θ²)²``, start ``(1, 1)``,
  optimum ``(0, -1)``, best response ``w*(θ) = -1`` (``θ ≠ 0``);
* toy 2: ``Q_w(s, a) = w a``, ``J = wθ``, ``L = (wθ + θ²)²``, start ``(2, 2)``,
  optimum ``(0, 0)``, best response ``w*(θ) = -θ``.

One step is the simultaneous plain-gradient update of Eq. (2)/(4)/(7),

    θ ← θ + A·D(θ, w),        w ← w - B·∂L/∂w(θ, w),

with ``D`` from :func:`stackrl.core.stackelberg.actor_direction` on a batch of one (a dummy
``(1, 1)`` observation) and the target ``y = -θ²`` recomputed from the current ``θ`` and held
fixed inside the step: the stop-gradient ``L`` of Sec. 3, ``L = (Q_w - ⊥[Q^π])²``. The methods:

* ``ddpg``: ``curvature="none"``, ``D = ∂J/∂θ``;
* ``sddpg``: ``curvature="hessian"``, ``solver="exact"`` (Eq. 2 with Eqs. 5-6);
* ``fsddpg``: ``curvature="gauss-newton"``, ``estimator="per-sample"``, ``solver="exact"``
  (Eq. 7). With one critic parameter ``K2`` is ``1 x 1``, so the paper's block-diagonal solver
  with block size 1 (the ``fsddpg`` preset) is the exact solve.

``through_target=True`` is the algebra of Appendix D: ``L`` is differentiated through its
target, ``L(θ, w) = (Q_w(θ) - y(θ))²`` with ``y(θ) = -θ²`` not stop-gradiented, so ``K1`` (and,
for Gauss-Newton, the row ``∂r/∂θ`` of the residual ``r = Q_w - y``) sees ``∂y/∂θ = -2θ``. It is
computed by the same core, applied to the shifted critic ``Q̃_w(a) = Q_w(a) - y(a)`` with target
0: ``K1``, ``K2`` and ``∂J/∂w`` of ``Q̃`` are those of the full ``L``; only its ``∂J̃/∂θ`` differs
from ``∂J/∂θ`` and is swapped back. The critic's own gradient ``∂L/∂w`` does not depend on the
choice.

Closed forms (``λ`` = damping; checked in ``tests/experiments/test_toys.py``; TT is
``through_target=True``):

* ddpg: toy 1 ``2wθ``; toy 2 ``w``.
* sddpg: toy 1 ``2wθ - 4(2w+1)θ⁵/(2θ⁴+λ)``; toy 2 ``w - (2wθ + 2(wθ+θ²))θ/(2θ²+λ)``.
* fsddpg: toy 1 ``2wθ·λ/(2θ⁴+λ)``; toy 2 ``w·λ/(2θ²+λ)``.
* sddpg, TT: toy 1 ``2wθ - 8(w+1)θ⁵/(2θ⁴+λ)``; toy 2 ``w - (4wθ + 6θ²)θ/(2θ²+λ)``.
* fsddpg, TT: toy 1 ``2wθ - 4(w+1)θ⁵/(2θ⁴+λ)``; toy 2 ``w - 2(w+2θ)θ²/(2θ²+λ)``.
* critic: toy 1 ``∂L/∂w = 2(wθ²+θ²)θ²``; toy 2 ``∂L/∂w = 2(wθ+θ²)θ``.

Gauss-Newton with a batch of one is property 3 of docs/method.md §3:
``|w| ≥ B``, so the correction cancels ``∂J/∂θ`` up to the factor ``λ/(K2+λ)``.

Everything here runs in float64 (``jax.enable_x64``). Theorem 1's constants (Sec. 5, App. D)
come from the Jacobian ``M`` of the step map at the optimum: the paper's ``J_S`` is the Jacobian
of its dynamics ``ξ = [-D, τ ∂L/∂w]`` with ``τ = B/A``, and ``M = I - A·J_S``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from stackrl.algos.config import ConfigError
from stackrl.core.stackelberg import actor_direction, actor_direction_and_info
from stackrl.experiments.plots import save_figure

EXAMPLES = (1, 2)
METHODS = ("ddpg", "sddpg", "fsddpg")
METHOD_OPTIONS: dict[str, dict[str, Any]] = {
    "ddpg": {"curvature": "none"},
    "sddpg": {"curvature": "hessian", "solver": "exact"},
    "fsddpg": {"curvature": "gauss-newton", "estimator": "per-sample", "solver": "exact"},
}
COLORS = {"ddpg": "tab:red", "sddpg": "tab:blue", "fsddpg": "tab:green"}
CSV_COLUMNS = ("t", "theta", "w", "distance", "L", "J")

# Thresholds of the sweep's verdicts (docs/reproduction/toys.md says why).
CONVERGED = 1e-2  # distance (w-w*)² + (θ-θ*)² below this, to the end of the run: converged
BEST_RESPONSE = 0.1  # |w - w*(θ)| below this: inside the best-response region
CYCLE_RATIO = 0.95  # peak distance of the last quarter / third quarter at least this: a cycle

# The paper's stated local rates for toy 1 (Sec. 5 and App. D).
PAPER_RATES = {
    "sddpg": "O(1^{T/2}) (Sec. 5 and App. D)",
    "fsddpg": "O(0.75^{T/2}) (Sec. 5), O(0.5^{T/2}) (App. D)",
    "ddpg": "not stated",
}


@dataclass(frozen=True)
class Toy:
    """One toy example of Sec. 6.1: ``Q_w(a) = w·a^power``, ``Q^π = -θ²``."""

    example: int
    power: int
    start: tuple[float, float]
    optimum: tuple[float, float]

    def q(self, theta, w):
        """``Q_w(π_θ) = J(θ, w) = wθ^p`` (NumPy or JAX arrays)."""
        return w * theta**self.power

    def loss(self, theta, w):
        """``L(θ, w) = (wθ^p + θ²)²``, the value of the TD loss (its target is ``-θ²``)."""
        return (w * theta**self.power + theta**2) ** 2

    def best_response(self, theta):
        """``w*(θ) = argmin_w L(θ, w)``: ``-1`` (toy 1, ``θ ≠ 0``) or ``-θ`` (toy 2)."""
        if self.example == 1:
            return -1.0 + 0.0 * theta
        return -theta

    def distance(self, theta, w):
        """Distance to the optimum of Sec. 6.1, ``(w - w*)² + (θ - θ*)²``."""
        return (w - self.optimum[1]) ** 2 + (theta - self.optimum[0]) ** 2


TOYS: dict[int, Toy] = {
    1: Toy(example=1, power=2, start=(1.0, 1.0), optimum=(0.0, -1.0)),
    2: Toy(example=2, power=1, start=(2.0, 2.0), optimum=(0.0, 0.0)),
}


# --------------------------------------------------------------------------- the step map


def _pi_fn(theta: jax.Array, obs: jax.Array) -> jax.Array:
    """``π_θ(s) = θ`` for every state: ``(B, 1)``."""
    return jnp.broadcast_to(theta[None, :], (obs.shape[0], theta.shape[0]))


@functools.cache
def _q_fns(power: int):
    """``(Q, Q̃)``: the critic ``w·a^p`` and the shifted critic ``w·a^p + a²`` (= ``Q - y(a)``)."""

    def q_fn(w, obs, act):
        return w[0] * act[:, 0] ** power

    def q_shifted(w, obs, act):
        return w[0] * act[:, 0] ** power + act[:, 0] ** 2

    return q_fn, q_shifted


def target_value(theta: jax.Array) -> jax.Array:
    """``y = Q^π(θ) = -θ²`` (reward ``-θ²``, Sec. 6.1)."""
    return -(theta**2)


def toy_direction(
    toy: Toy,
    theta: jax.Array,
    w: jax.Array,
    method: str,
    damping: float,
    through_target: bool = False,
) -> jax.Array:
    """The actor direction ``D`` (scalar) of ``method`` at ``(θ, w)``, from the core.

    Stop-gradient (default): ``D = ∂J/∂θ - K1 (K2 + λ)^-1 ∂J/∂w`` with ``K1, K2`` of
    ``L = (Q_w(θ) - ⊥y)²`` (Eq. 2 for ``sddpg``, Eq. 7 for ``fsddpg``). ``through_target``:
    ``K1, K2`` of ``(Q_w(θ) - y(θ))²`` (Appendix D), through the shifted critic.
    """
    q_fn, q_shifted = _q_fns(toy.power)
    th = jnp.reshape(theta, (1,))
    wv = jnp.reshape(w, (1,))
    obs = jnp.zeros((1, 1), th.dtype)
    options = dict(METHOD_OPTIONS[method], damping=damping)
    if method == "ddpg" or not through_target:
        d = actor_direction(q_fn, _pi_fn, th, wv, obs, target_value(th), **options)
        return d[0]
    grad_theta_j = actor_direction(q_fn, _pi_fn, th, wv, obs, target_value(th), curvature="none")
    d_shifted, info = actor_direction_and_info(
        q_shifted, _pi_fn, th, wv, obs, jnp.zeros((1,), th.dtype), **options
    )
    return (grad_theta_j + d_shifted - info.grad_theta_j)[0]


def critic_gradient(toy: Toy, theta: jax.Array, w: jax.Array) -> jax.Array:
    """``∂L/∂w`` with the target ``y = -θ²`` held fixed: ``2(wθ^p - y)θ^p``.

    ``y`` depends on ``θ`` only, so differentiating in ``w`` holds it fixed; the Jacobian of
    the step map still sees ``y(θ)``, recomputed every step, as the dynamics do.
    """
    y = target_value(theta)
    return jax.grad(lambda wv: (toy.q(theta, wv) - y) ** 2)(w)


def step_map(
    toy: Toy,
    state: jax.Array,
    method: str,
    lr: float | jax.Array,
    critic_lr: float | jax.Array,
    damping: float,
    through_target: bool = False,
) -> jax.Array:
    """One simultaneous step ``(θ, w) -> (θ + A·D, w - B·∂L/∂w)`` (Eq. 4 / Eq. 7)."""
    theta, w = state[0], state[1]
    d = toy_direction(toy, theta, w, method, damping, through_target)
    g = critic_gradient(toy, theta, w)
    return jnp.stack([theta + lr * d, w - critic_lr * g])


@functools.cache
def _simulator(example: int, method: str, damping: float, through_target: bool, steps: int):
    """Jitted ``(start, lrs, critic_lrs) -> (n, steps+1, 2)``, vmapped over step-size pairs."""
    toy = TOYS[example]

    def run(start, lr, critic_lr):
        def body(x, _):
            x1 = step_map(toy, x, method, lr, critic_lr, damping, through_target)
            return x1, x1

        _, xs = jax.lax.scan(body, start, None, length=steps)
        return jnp.concatenate([start[None], xs])

    return jax.jit(jax.vmap(run, in_axes=(None, 0, 0)))


def simulate_many(
    toy: Toy,
    method: str,
    steps: int,
    lrs: Sequence[float],
    critic_lrs: Sequence[float],
    damping: float,
    through_target: bool = False,
    start: tuple[float, float] | None = None,
) -> np.ndarray:
    """Trajectories for the step-size pairs ``zip(lrs, critic_lrs)``: ``(n, steps+1, 2)``."""
    with jax.enable_x64(True):
        fn = _simulator(toy.example, method, float(damping), bool(through_target), int(steps))
        x0 = jnp.asarray(toy.start if start is None else start, jnp.float64)
        out = fn(x0, jnp.asarray(lrs, jnp.float64), jnp.asarray(critic_lrs, jnp.float64))
        return np.asarray(out)


def simulate(
    toy: Toy,
    method: str,
    steps: int,
    lr: float,
    critic_lr: float,
    damping: float,
    through_target: bool = False,
    start: tuple[float, float] | None = None,
) -> np.ndarray:
    """One trajectory, ``(steps+1, 2)`` columns ``θ, w``; row 0 is the start."""
    return simulate_many(toy, method, steps, [lr], [critic_lr], damping, through_target, start)[0]


def trajectory_columns(toy: Toy, traj: np.ndarray) -> dict[str, np.ndarray]:
    """The CSV columns ``t, theta, w, distance, L, J`` of a trajectory."""
    theta, w = traj[:, 0], traj[:, 1]
    with np.errstate(all="ignore"):
        return {
            "t": np.arange(len(traj)),
            "theta": theta,
            "w": w,
            "distance": toy.distance(theta, w),
            "L": toy.loss(theta, w),
            "J": toy.q(theta, w),
        }


def write_trajectory_csv(path: Path, columns: dict[str, np.ndarray], method: str | None = None):
    """Write one trajectory (``method`` given: with a leading ``method`` column)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (["method"] if method else []) + list(CSV_COLUMNS)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        _write_rows(writer, columns, method)
    return path


def _write_rows(writer, columns: dict[str, np.ndarray], method: str | None) -> None:
    for i in range(len(columns["t"])):
        row = [int(columns["t"][i])] + [f"{float(columns[c][i]):.12g}" for c in CSV_COLUMNS[1:]]
        writer.writerow(([method] if method else []) + row)


# --------------------------------------------------------------------------- metrics, sweep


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


SWEEP_LRS = (0.01, 0.05, 0.1, 0.2)
SWEEP_CRITIC_LRS = (0.001, 0.01, 0.05, 0.1, 0.2)
SWEEP_DAMPINGS = (1e-5, 1e-3, 1e-1)


TARGET_MODES = {
    # mode: (sddpg differentiates L through its target, fsddpg does)
    "stop-gradient": (False, False),
    "through": (True, True),
    "appendix-d": (True, False),  # App. D's algebra: SDDPG's K1 through y, FSDDPG's k1 plain
}


def sweep(
    examples: Sequence[int] = EXAMPLES,
    lrs: Sequence[float] = SWEEP_LRS,
    critic_lrs: Sequence[float] = SWEEP_CRITIC_LRS,
    dampings: Sequence[float] = SWEEP_DAMPINGS,
    steps: int = 2000,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every method on the grid ``A × B × λ``: ``(runs, claims)`` rows for two CSV files.

    ``runs``: :func:`trajectory_metrics` of each (example, method, target, A, B, λ).
    ``claims``: :func:`claim_verdicts` of each (example, mode, A, B, λ), for the modes of
    ``TARGET_MODES`` (DDPG has no ``L`` in its direction: the same run in every mode).
    """
    pairs = [(a, b) for a in lrs for b in critic_lrs]
    a_list, b_list = [p[0] for p in pairs], [p[1] for p in pairs]
    runs: list[dict[str, Any]] = []
    claims: list[dict[str, Any]] = []
    for example in examples:
        toy = TOYS[example]
        ddpg = simulate_many(toy, "ddpg", steps, a_list, b_list, 0.0)
        for lam in dampings:
            trajs = {("ddpg", tt): ddpg for tt in (False, True)}
            for method in ("sddpg", "fsddpg"):
                for tt in (False, True):
                    trajs[method, tt] = simulate_many(toy, method, steps, a_list, b_list, lam, tt)
            for i, (a, b) in enumerate(pairs):
                base = {"example": example, "lr": a, "critic_lr": b, "damping": lam}
                per = {key: trajectory_metrics(toy, traj[i]) for key, traj in trajs.items()}
                for (method, tt), m in per.items():
                    if method == "ddpg" and tt:
                        continue
                    target = "through" if tt else "stop-gradient"
                    runs.append({**base, "steps": steps, "method": method, "target": target, **m})
                for mode, (s_tt, f_tt) in TARGET_MODES.items():
                    chosen = {
                        "ddpg": per["ddpg", False],
                        "sddpg": per["sddpg", s_tt],
                        "fsddpg": per["fsddpg", f_tt],
                    }
                    verdicts = claim_verdicts(example, chosen)
                    claims.append(
                        {**base, "target": mode, **{k: int(v) for k, v in verdicts.items()}}
                    )
    return runs, claims


def write_rows_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    """Rows of dicts to CSV (union of keys, in first-seen order; ``None`` as empty)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in keys})
    return path


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


CLAIM_COLUMNS = (("T1", 1), ("T2", 1), ("T3", 2), ("T4", 2), ("T5", 1), ("T5", 2))


def summarize_sweep(runs: list[dict[str, Any]], claims: list[dict[str, Any]]) -> str:
    """Markdown tables of a :func:`sweep`: where each claim holds, and each method's runs."""
    lams = sorted({r["damping"] for r in claims})
    lines = [
        "### Where each claim holds: (A, B) cells out of the grid, per target mode and λ",
        "",
        "| claim | mode | " + " | ".join(f"λ = {lam:g}" for lam in lams) + " |",
        "|---|---|" + "---|" * len(lams),
    ]
    present = {r["example"] for r in claims}
    for key, example in CLAIM_COLUMNS:
        if example not in present:
            continue
        for mode in TARGET_MODES:
            cells = []
            for lam in lams:
                sel = [
                    r
                    for r in claims
                    if r["target"] == mode and r["example"] == example and r["damping"] == lam
                ]
                hold = [f"({r['lr']:g}, {r['critic_lr']:g})" for r in sel if r.get(key)]
                text = f"{len(hold)}/{len(sel)}"
                if 0 < len(hold) <= 6:
                    text += ": " + " ".join(hold)
                cells.append(text)
            lines.append(f"| {key} (toy {example}) | {mode} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Each method over the grid: converged runs, median steps to converge, median final "
        "distance, diverged runs",
        "",
        "| toy | target | method | λ | converged | median t | median final distance | diverged |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for example in sorted(present):
        for target in ("stop-gradient", "through"):
            for method in METHODS:
                if method == "ddpg" and target == "through":
                    continue
                for lam in lams:
                    sel = [
                        r
                        for r in runs
                        if r["example"] == example
                        and r["target"] == target
                        and r["method"] == method
                        and r["damping"] == lam
                    ]
                    conv = [r["t_converged"] for r in sel if r["t_converged"] is not None]
                    med_t = f"{float(np.median(conv)):g}" if conv else "–"
                    med_d = float(np.median([r["final_distance"] for r in sel]))
                    div = sum(bool(r["diverged"]) for r in sel)
                    lam_text = "any" if method == "ddpg" else f"{lam:g}"
                    lines.append(
                        f"| {example} | {target} | {method} | {lam_text} | {len(conv)}/{len(sel)} "
                        f"| {med_t} | {med_d:.3g} | {div} |"
                    )
                    if method == "ddpg":
                        break
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- Theorem 1 / App. D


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


# --------------------------------------------------------------------------- plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _limits(toy: Toy, trajs: dict[str, np.ndarray]) -> tuple[float, float, float, float]:
    pts = np.concatenate([t[np.all(np.isfinite(t), axis=1)] for t in trajs.values()])
    pts = np.concatenate([pts, np.asarray([toy.optimum, toy.start])])
    pts = np.clip(pts, -50.0, 50.0)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.1 * np.maximum(hi - lo, 0.5)
    return lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]


def _draw_paths(ax, toy: Toy, trajs: dict[str, np.ndarray]) -> None:
    for method, traj in trajs.items():
        ok = np.all(np.isfinite(traj), axis=1)
        ax.plot(
            traj[ok, 0],
            traj[ok, 1],
            color=COLORS.get(method, None),
            lw=1.2,
            marker=".",
            markersize=2,
            label=method.upper(),
        )
    ax.plot(*toy.start, "ko", ms=5, label="start")
    ax.plot(*toy.optimum, "k*", ms=11, label="optimum")
    ax.set_xlabel("θ (actor)")
    ax.set_ylabel("w (critic)")


def plot_trajectories(
    toy: Toy, trajs: dict[str, np.ndarray], out_dir: Path, title: str = ""
) -> list[Path]:
    """The PNGs of Fig. 1 / Fig. 7 for one run: paths over contours of ``L``, of ``J(θ, w)``,
    of ``J(θ, w*(θ))`` (with the best-response curve and region), and distance against ``t``."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    x0, x1, y0, y1 = _limits(toy, trajs)
    tg, wg = np.meshgrid(np.linspace(x0, x1, 300), np.linspace(y0, y1, 300))
    paths = []

    panels = {
        "trajectory_L.png": (
            np.log10(toy.loss(tg, wg) + 1e-12),
            "log10 L(θ, w)",
            "over contours of the critic loss L(θ, w)",
        ),
        "trajectory_J.png": (toy.q(tg, wg), "J(θ, w)", "over contours of J(θ, w)"),
        "trajectory_J_best_response.png": (
            toy.q(tg, toy.best_response(tg)),
            "J(θ, w*(θ)) = -θ²",
            "over contours of J(θ, w*(θ)); dashed: w*(θ), shaded: |w - w*(θ)| < 0.1",
        ),
    }
    for name, (field, label, what) in panels.items():
        fig, ax = plt.subplots(figsize=(6.0, 4.8), dpi=120)
        cs = ax.contourf(tg, wg, field, levels=30, cmap="viridis", alpha=0.85)
        fig.colorbar(cs, ax=ax, label=label)
        if name == "trajectory_J_best_response.png":
            br = toy.best_response(tg[0])
            ax.plot(tg[0], br, "w--", lw=1.2, label="w*(θ)")
            ax.fill_between(tg[0], br - BEST_RESPONSE, br + BEST_RESPONSE, color="w", alpha=0.3)
        _draw_paths(ax, toy, trajs)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_title(f"{title}\n{what}", fontsize=9)
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        fig.savefig(out_dir / name)
        plt.close(fig)
        paths.append(out_dir / name)

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for method, traj in trajs.items():
        with np.errstate(all="ignore"):
            dist = toy.distance(traj[:, 0], traj[:, 1])
        ax.semilogy(np.arange(len(dist)), dist, color=COLORS.get(method), label=method.upper())
    ax.set_xlabel("step t")
    ax.set_ylabel("(w - w*)² + (θ - θ*)²")
    ax.set_title(f"{title}\ndistance to the optimum", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "distance.png")
    plt.close(fig)
    paths.append(out_dir / "distance.png")
    return paths


def plot_sweep(claims: list[dict[str, Any]], out: Path) -> Path:
    """One panel per (claim, target mode): a grid of A × B per damping, filled where it holds."""
    plt = _pyplot()
    names = ["T1", "T2", "T3", "T4", "T5 (toy 1)", "T5 (toy 2)"]
    present = {r["target"] for r in claims}
    targets = [t for t in TARGET_MODES if t in present]
    lrs = sorted({r["lr"] for r in claims})
    blrs = sorted({r["critic_lr"] for r in claims})
    lams = sorted({r["damping"] for r in claims})
    fig, axes = plt.subplots(
        len(targets), len(names), figsize=(2.6 * len(names), 2.7 * len(targets)), dpi=110
    )
    axes = np.atleast_2d(axes)
    for i, target in enumerate(targets):
        for j, name in enumerate(names):
            key, example = name.split(" ")[0], None
            if name.startswith("T5"):
                example = 1 if "1" in name else 2
            ax = axes[i, j]
            grid = np.full((len(lams) * len(blrs), len(lrs)), np.nan)
            for r in claims:
                if r["target"] != target or key not in r or r[key] == "":
                    continue
                if example is not None and r["example"] != example:
                    continue
                row = lams.index(r["damping"]) * len(blrs) + blrs.index(r["critic_lr"])
                grid[row, lrs.index(r["lr"])] = r[key]
            ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
            ax.set_xticks(range(len(lrs)), [f"{a:g}" for a in lrs], fontsize=6)
            ax.set_yticks(
                range(len(lams) * len(blrs)),
                [
                    f"λ={lam:g} B={b:g}" if k == 0 else f"B={b:g}"
                    for lam in lams
                    for k, b in enumerate(blrs)
                ],
                fontsize=5,
            )
            for k in range(1, len(lams)):
                ax.axhline(k * len(blrs) - 0.5, color="k", lw=1)
            ax.set_xlabel("A (actor lr)", fontsize=7)
            ax.set_title(f"{name}, {target}", fontsize=8)
    fig.suptitle("Where each claim holds (green) or not (red)", fontsize=10)
    return save_figure(fig, out)


def plot_local_rate(
    example: int,
    lr: float,
    critic_lr: float,
    damping: float,
    out: Path,
    offsets: Sequence[float] = (1e-2, 1e-1),
    steps: int = 200,
) -> Path:
    """Distance ratio ``d_t/d_0`` from ``optimum + (δ, δ)`` per method and target mode, one panel
    per offset ``δ``, beside the squared-distance bounds ``r^t`` of the paper's rates (T6)."""
    plt = _pyplot()
    toy = TOYS[example]
    fig, axes = plt.subplots(1, len(offsets), figsize=(5.2 * len(offsets), 4.2), dpi=120)
    t = np.arange(steps + 1)
    for ax, offset in zip(np.atleast_1d(axes), offsets, strict=True):
        start = (toy.optimum[0] + offset, toy.optimum[1] + offset)
        for tt, style in ((False, "-"), (True, ":")):
            for method in METHODS:
                if method == "ddpg" and tt:
                    continue
                traj = simulate(toy, method, steps, lr, critic_lr, damping, tt, start)
                with np.errstate(all="ignore"):
                    d = toy.distance(traj[:, 0], traj[:, 1])
                label = method.upper() + (", through target" if tt else "")
                ax.semilogy(t, d / d[0], style, color=COLORS[method], label=label, lw=1.4)
        for rate in (0.75, 0.5):
            ax.semilogy(t, rate**t, "k--", lw=0.8, alpha=0.6)
            k = min(15, steps)
            ax.annotate(f"{rate}^t (paper's rate)", (t[k], rate**k), fontsize=7)
        ax.set_ylim(1e-6, 10)
        ax.set_xlabel("step t")
        ax.set_ylabel("d_t / d_0")
        ax.set_title(f"start: optimum + ({offset:g}, {offset:g})", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"toy {example}, A={lr:g}, B={critic_lr:g}, λ={damping:g}", fontsize=10)
    return save_figure(fig, out)


# --------------------------------------------------------------------------- command line


def _parse_example(value: str) -> int:
    if value not in ("1", "2"):
        raise ConfigError(f"--example={value!r} is not allowed; choose 1 or 2")
    return int(value)


def _parse_int(flag: str, value: str, minimum: int) -> int:
    try:
        number = int(value)
    except ValueError:
        number = None
    if number is None or number < minimum:
        raise ConfigError(f"{flag}={value!r} is not allowed; it must be an integer >= {minimum}")
    return number


def _parse_float(flag: str, value: str, *, positive: bool) -> float:
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    ok = math.isfinite(number) and (number > 0 if positive else number >= 0)
    if not ok:
        what = "> 0" if positive else ">= 0"
        raise ConfigError(f"{flag}={value!r} is not allowed; it must be a finite number {what}")
    return number


def _common_parser(prog: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--example", default="1", help="toy example: 1 or 2 (default 1)")
    parser.add_argument("--lr", default="0.1", help="actor step size A > 0 (default 0.1)")
    parser.add_argument("--critic-lr", default="0.1", help="critic step size B > 0 (default 0.1)")
    parser.add_argument("--damping", default="1e-5", help="damping λ >= 0 (default 1e-5)")
    return parser


def cmd_toy(args: list[str]) -> int:
    """``stackrl toy``: simulate one toy, write ``trajectory*.csv`` and the PNGs of Fig. 1/7."""
    parser = _common_parser(
        "stackrl toy",
        "Simulate a toy example of Sec. 6.1 (theta += A*D, w -= B*dL/dw) and plot it.",
    )
    parser.add_argument("--method", default="all", help="ddpg, sddpg, fsddpg or all (default)")
    parser.add_argument("--steps", default="500", help="number of steps N >= 1 (default 500)")
    parser.add_argument(
        "--through-target",
        action="store_true",
        help="differentiate L through its target -theta^2 (App. D) instead of stop-gradient",
    )
    parser.add_argument("--out", default=None, help="output folder (default runs/toys/toy<N>)")
    parser.add_argument("--figures", default=None, help="write the PNGs here (default: --out)")
    ns = parser.parse_args(args)
    example = _parse_example(ns.example)
    if ns.method not in (*METHODS, "all"):
        raise ConfigError(
            f"--method={ns.method!r} is not allowed; choose one of ddpg, sddpg, fsddpg, all"
        )
    steps = _parse_int("--steps", ns.steps, 1)
    lr = _parse_float("--lr", ns.lr, positive=True)
    critic_lr = _parse_float("--critic-lr", ns.critic_lr, positive=True)
    damping = _parse_float("--damping", ns.damping, positive=False)
    out = Path(ns.out) if ns.out else Path("runs") / "toys" / f"toy{example}"
    methods = list(METHODS) if ns.method == "all" else [ns.method]

    toy = TOYS[example]
    trajs = {m: simulate(toy, m, steps, lr, critic_lr, damping, ns.through_target) for m in methods}
    out.mkdir(parents=True, exist_ok=True)
    if len(methods) == 1:
        write_trajectory_csv(out / "trajectory.csv", trajectory_columns(toy, trajs[methods[0]]))
    else:
        with (out / "trajectory.csv").open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["method", *CSV_COLUMNS])
            for m in methods:
                columns = trajectory_columns(toy, trajs[m])
                _write_rows(writer, columns, m)
                write_trajectory_csv(out / f"trajectory_{m}.csv", columns)
    target = "through target" if ns.through_target else "stop-gradient target"
    title = f"toy {example}: A={lr:g}, B={critic_lr:g}, λ={damping:g}, {target}"
    pngs = plot_trajectories(toy, trajs, Path(ns.figures) if ns.figures else out, title)
    config = {
        "example": example,
        "methods": methods,
        "steps": steps,
        "lr": lr,
        "critic_lr": critic_lr,
        "damping": damping,
        "through_target": ns.through_target,
        "command": "stackrl toy " + " ".join(args),
    }
    (out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    for m in methods:
        metrics = trajectory_metrics(toy, trajs[m])
        print(
            f"{m:<7} final theta={trajs[m][-1, 0]:.6g} w={trajs[m][-1, 1]:.6g} "
            f"distance={metrics['final_distance']:.4g} "
            f"peak distance={metrics['peak_distance']:.4g} "
            f"converged at t={metrics['t_converged']}"
        )
    print(
        f"wrote {out / 'trajectory.csv'} and {', '.join(p.name for p in pngs)} in {pngs[0].parent}"
    )
    return 0


def _json_row(row: dict[str, Any]) -> dict[str, Any]:
    """``eig_M`` as ``[re, im]`` pairs, NaN as ``None``: plain JSON."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None if math.isnan(v) else str(v)
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    out = {k: clean(v) for k, v in row.items() if k != "eig_M"}
    out["eig_M"] = [[clean(float(z.real)), clean(float(z.imag))] for z in row["eig_M"]]
    return out


def _flat_row(row: dict[str, Any]) -> dict[str, Any]:
    """A rate row for CSV: matrices and eigenvalues as text."""
    out = dict(row)
    out["eig_M"] = _fmt_complex(row["eig_M"])
    for key in ("M", "J_S", "eig_S"):
        out[key] = json.dumps(np.round(np.asarray(row[key]), 12).tolist())
    return out


def cmd_toy_rate(args: list[str]) -> int:
    """``stackrl toy-rate``: Jacobian of each method's step map at the optimum, Theorem 1's
    constants, beside the rates the paper states."""
    parser = _common_parser(
        "stackrl toy-rate",
        "Local rate at the optimum of a toy: eig of the step map's Jacobian, Theorem 1's "
        "v, psi and 1 - v/(2 psi).",
    )
    parser.add_argument(
        "--out", default=None, help="also write rates.csv, rates.json and local_rate.png here"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ns = parser.parse_args(args)
    example = _parse_example(ns.example)
    lr = _parse_float("--lr", ns.lr, positive=True)
    critic_lr = _parse_float("--critic-lr", ns.critic_lr, positive=True)
    damping = _parse_float("--damping", ns.damping, positive=False)
    rows = rate_table(example, lr, critic_lr, damping)
    paper = paper_appendix_d_example() if example == 1 else {}
    if ns.out:
        out = Path(ns.out)
        write_rows_csv(out / "rates.csv", [_flat_row(r) for r in rows])
        payload = {"rows": [_json_row(r) for r in rows], "paper_appendix_d": paper}
        (out / "rates.json").write_text(json.dumps(payload, indent=1) + "\n")
        plot_local_rate(example, lr, critic_lr, damping, out / "local_rate.png")
    if ns.json:
        print(json.dumps({"rows": [_json_row(r) for r in rows], "paper_appendix_d": paper}))
        return 0
    toy = TOYS[example]
    print(
        f"toy {example} at the optimum (theta, w) = {toy.optimum}; A={lr:g}, B={critic_lr:g}, "
        f"tau=B/A={critic_lr / lr:g}, damping={damping:g}"
    )
    print("M: Jacobian of (theta, w) -> (theta + A*D, w - B*dL/dw); J_S = (I - M)/A;")
    print(
        "S = (J_S + J_S^T)/2; v = lambda_min(S)^2; psi = lambda_max(J_S^T J_S); "
        "rate O((1-v/2psi)^{T/2})"
    )
    print("Theorem 1 assumes S positive definite (column S>0).")
    print(format_rate_rows(rows))
    if example == 1:
        print("\npaper's stated local rates for toy 1:")
        for name, text in PAPER_RATES.items():
            print(f"  {name}: {text}")
        print("Appendix D's printed matrices, taken as given:")
        for name, r in paper.items():
            print(
                f"  {name}: lambda_min(S)={r['lambda_min_S']:g} v={r['v']:g} psi={r['psi']:g} "
                f"1-v/2psi={r['rate']:g} S positive definite: {r['S_positive_definite']}"
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m stackrl.experiments.toys sweep --out results/toys``: the (A, B, λ) grid of
    :func:`sweep`, its CSVs and ``sweep_summary.md`` (and the verdict grid with ``--figure``)."""
    parser = argparse.ArgumentParser(prog="python -m stackrl.experiments.toys")
    parser.add_argument("what", choices=["sweep"])
    parser.add_argument("--quiet", action="store_true", help="do not print the summary tables")
    parser.add_argument("--out", default="results/toys")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--examples", default="1,2", help="comma-separated toy examples")
    parser.add_argument("--dampings", default=",".join(f"{x:g}" for x in SWEEP_DAMPINGS))
    parser.add_argument("--figure", default=None, help="also draw the verdict grid here (PNG)")
    ns = parser.parse_args(argv)
    examples = [_parse_example(x) for x in ns.examples.split(",")]
    dampings = [_parse_float("--dampings", x, positive=False) for x in ns.dampings.split(",")]
    steps = _parse_int("--steps", str(ns.steps), 1)
    runs, claims = sweep(examples=examples, dampings=dampings, steps=steps)
    out = Path(ns.out)
    write_rows_csv(out / "sweep_runs.csv", runs)
    write_rows_csv(out / "sweep_claims.csv", claims)
    summary = summarize_sweep(runs, claims)
    (out / "sweep_summary.md").write_text(summary)
    if not ns.quiet:
        print(summary)
    if ns.figure:
        plot_sweep(claims, Path(ns.figure))
    for target in TARGET_MODES:
        rows = [r for r in claims if r["target"] == target]
        summary = []
        for key in ("T1", "T2", "T3", "T4", "T5"):
            for example in EXAMPLES:
                vals = [r[key] for r in rows if key in r and r["example"] == example]
                if vals:
                    summary.append(f"{key}(toy {example}) {sum(vals)}/{len(vals)}")
        print(f"{target}: " + ", ".join(summary))
    print(f"wrote sweep_runs.csv, sweep_claims.csv and sweep_summary.md in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
