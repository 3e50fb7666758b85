"""The toys' figures: trajectories (Fig. 1, Fig. 7), the sweep's verdict grid, local rates."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from stackrl.experiments.plots import save_figure
from stackrl.experiments.toys.grid import TARGET_MODES
from stackrl.experiments.toys.model import BEST_RESPONSE, COLORS, METHODS, TOYS, Toy, simulate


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
