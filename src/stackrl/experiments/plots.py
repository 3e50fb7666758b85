"""Learning-curve plots from run directories (progress.csv)."""

from __future__ import annotations

import math
from pathlib import Path

from stackrl.train.files import read_csv


def save_figure(fig, out: Path, close: bool = True) -> Path:
    """Lay out, write (creating the folder) and, unless ``close`` is False (the figure is
    written again in another format), close a matplotlib figure.

    The same figure gives the same bytes: an SVG gets no date and element ids from a fixed
    salt, so regenerating committed plots changes only those whose data changed."""
    import matplotlib
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".svg":
        with matplotlib.rc_context({"svg.hashsalt": "stackrl"}):
            fig.savefig(out, metadata={"Date": None})
    else:
        fig.savefig(out)
    if close:
        plt.close(fig)
    return out


def plot_learning_curves(
    runs: dict[str, Path], out: Path, title: str = "", with_direction: bool = False
) -> Path:
    """Evaluation return (mean ± std over evaluation episodes) against steps, one line a run;
    with ``with_direction`` a second panel shows cos(D, ∇θJ) from diagnostics.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if with_direction:
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11.0, 4.0), dpi=120)
    else:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for label, run in runs.items():
        rows = read_csv(Path(run) / "progress.csv")
        steps = [r["step"] for r in rows]
        mean = [r["eval_return_mean"] for r in rows]
        std = [r["eval_return_std"] for r in rows]
        (line,) = ax.plot(steps, mean, label=label, marker="o", markersize=3)
        ax.fill_between(
            steps,
            [m - s for m, s in zip(mean, std, strict=True)],
            [m + s for m, s in zip(mean, std, strict=True)],
            color=line.get_color(),
            alpha=0.2,
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    if with_direction:
        for label, run in runs.items():
            rows = read_csv(Path(run) / "diagnostics.csv")
            ax2.plot([r["step"] for r in rows], [r["cos_d_dpg"] for r in rows], label=label)
        ax2.axhline(0.0, color="grey", lw=0.8)
        ax2.set_ylim(-1.05, 1.05)
        ax2.set_xlabel("environment steps")
        # ∇θJ is the family's plain actor gradient: DPG's, or SAC's reparameterised one.
        ax2.set_ylabel("cos(D, ∇θJ): actor direction vs plain actor gradient")
        ax2.set_title("+1: the plain gradient's direction, -1: against it")
        ax2.grid(alpha=0.3)
        ax2.legend()
    return save_figure(fig, out)


def plot_run(run: Path, out: Path | None = None) -> list[Path]:
    """PNGs of one run directory: evaluation return, critic loss and actor objective, and the
    Stackelberg diagnostics (|D|, |∇θJ|, cos(D, ∇θJ), critic residual, CG residual) against
    steps. Written to ``out`` (default ``RUN/plots``); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run)
    out = Path(out) if out is not None else run / "plots"
    out.mkdir(parents=True, exist_ok=True)
    progress = read_csv(run / "progress.csv")
    diagnostics = read_csv(run / "diagnostics.csv") if (run / "diagnostics.csv").exists() else []
    paths = [plot_learning_curves({run.name: run}, out / "eval_return.png", title=str(run))]

    def panel_figure(name, rows, panels):
        fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), dpi=110)
        for ax, (key, label, log) in zip(axes, panels, strict=True):
            vals = [(r["step"], r.get(key, math.nan)) for r in rows]  # older runs lack some
            xs = [x for x, y in vals if y == y]
            ys = [y for x, y in vals if y == y]
            ax.plot(xs, ys)
            if not ys:
                ax.text(
                    0.5, 0.5, "not computed by this algorithm", ha="center", transform=ax.transAxes
                )
            ax.set_title(label)
            ax.set_xlabel("environment steps")
            if log and ys and min(ys) > 0:
                ax.set_yscale("log")
            ax.grid(alpha=0.3)
        paths.append(save_figure(fig, out / name))

    rows = diagnostics or progress
    panel_figure(
        "losses.png",
        rows,
        [
            ("critic_loss", "critic loss (TD)", True),
            ("actor_objective", "actor objective J", False),
        ],
    )
    panel_figure(
        "diagnostics.png",
        rows,
        [
            ("d_norm", "|D|", True),
            ("dpg_norm", "|∇θJ|", True),
            ("cos_d_dpg", "cos(D, ∇θJ)", False),
            ("critic_residual", "follower residual² (method.md §1)", True),
            ("cg_residual", "CG relative residual", True),
            ("action_saturation", "actions at the bounds", False),
        ],
    )
    return paths
