"""Learning-curve plots from run directories (progress.csv)."""

from __future__ import annotations

from pathlib import Path

from stackrl.train.files import read_csv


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
        ax2.set_ylabel("cos(D, ∇θJ): actor direction vs DPG gradient")
        ax2.set_title("+1: the DPG direction, -1: against it")
        ax2.grid(alpha=0.3)
        ax2.legend()
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
