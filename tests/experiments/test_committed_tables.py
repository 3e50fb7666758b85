"""The committed tables are what ``stackrl table`` writes from the committed runs.

The report quotes ``results/*/tables.md``; if the code that writes them changes (a new column,
a new seeding of the bootstrap) and the committed tables are not regenerated, the report and
the code disagree without anyone noticing. Each folder is regenerated here from a copy of its
committed files (``git ls-files``: a run in progress during a sweep is not committed, so it is
left out, as the tables leave it out) by the command of ``TABLES`` (a table of several folders
merges their copies), which the failure message prints.
The committed verdicts of ``stackrl compare`` are regenerated alike, by the command
docs/reproduction/stackelberg-td.md gives for each.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from stackrl.cli import main

pytestmark = pytest.mark.golden  # regenerates committed results tables

ROOT = Path(__file__).resolve().parents[2]
MAIN_ENVS = (
    "InvertedPendulum-v5,HalfCheetah-v5,Swimmer-v5,InvertedDoublePendulum-v5,Reacher-v5,"
    "Walker2d-v5,Ant-v5,Humanoid-v5"
)
# committed table -> (its sweep folders, merged in this order; the rest of its `stackrl table`)
TABLES = {
    "mujoco/tables.md": (["mujoco"], ["--envs", MAIN_ENVS]),
    "mujoco-anchor/tables.md": (["mujoco-anchor"], []),
    "mujoco-cosfix/tables.md": (["mujoco-cosfix"], []),
    "mujoco-saturation/tables.md": (["mujoco-saturation"], []),
    "mujoco-hessian/tables.md": (["mujoco-hessian"], []),
    "mujoco-hessian-15k/tables.md": (["mujoco-hessian-15k"], []),
    "stackelberg-td/tables.md": (
        ["mujoco", "stackelberg-td"],
        [
            "--steps",
            "300000",
            "--algos",
            "ddpg,td3,ddpg-live,td3-live,sddpg-td,std3-td,stddpg-zheng-actor-leads,"
            "stddpg-zheng-critic-leads,sac,stsac,stsac-zheng",
            "--unscored",
            "random",
        ],
    ),
    "stackelberg-td-corners/tables.md": (
        ["mujoco", "stackelberg-td-corners"],
        [
            "--steps",
            "300000",
            "--envs",
            "InvertedPendulum-v5",
            "--algos",
            "ddpg,fsddpg,fsddpg-listing,fsddpg+sign=1,fsddpg+estimator=batch-mean",
        ],
    ),
    "stackelberg-td-damping/tables.md": (
        ["mujoco", "stackelberg-td-damping"],
        [
            "--steps",
            "300000",
            "--envs",
            "InvertedPendulum-v5,HalfCheetah-v5",
            "--algos",
            ",".join(
                ["ddpg", "td3", "fsddpg", "fstd3"]
                + [
                    f"{a}+damping={lam}"
                    for a in ("fsddpg", "fstd3")
                    for lam in ("1e-3", "1e-1", "10")
                ]
            ),
        ],
    ),
}
# the seven environments of the paper budget without Humanoid (a batch judged before its last)
SEVEN_ENVS = (
    "InvertedPendulum-v5,InvertedDoublePendulum-v5,Swimmer-v5,HalfCheetah-v5,Reacher-v5,"
    "Walker2d-v5,Ant-v5"
)
ZHENG_DDPG_PAIRS = [
    f"stddpg-zheng-{leader}-leads:{base}"
    for leader in ("actor", "critic")
    for base in ("ddpg-live", "ddpg")
]


def paper_budget_compare(
    pairs: list[str],
    envs: str | None = None,
    unscored: str = "random",
    more_folders: tuple[str, ...] = (),
) -> tuple[list[str], list[str]]:
    """The folders and the rest of the `stackrl compare` command of a paper-budget verdict file
    (`more_folders`: sweep folders merged after the paper budget's own two)."""
    args = ["--steps", "300000", *(["--envs", envs] if envs else [])]
    args += [arg for pair in pairs for arg in ("--pair", pair)]
    return ["mujoco", "stackelberg-td", *more_folders], [*args, "--unscored", unscored]


NO_CORRECTION = "stsac-zheng+curvature=none+damping_decay=0"
ALPHA_ONLY = "sac+autotune=false+alpha=0.2"

# committed verdict file -> (its sweep folders, in order; the rest of its `stackrl compare` command)
VERDICTS = {
    "stackelberg-td/verdicts-batch1.md": paper_budget_compare(
        ["std3-td:td3-live", "std3-td:td3", "td3-live:td3"], unscored="drop"
    ),
    "stackelberg-td/verdicts-batch2.md": paper_budget_compare(
        ["sddpg-td:ddpg-live", "sddpg-td:ddpg", "ddpg-live:ddpg"]
    ),
    "stackelberg-td/verdicts-batch3.md": paper_budget_compare(ZHENG_DDPG_PAIRS),
    "stackelberg-td/verdicts-batch3-seven-envs.md": paper_budget_compare(
        ZHENG_DDPG_PAIRS, envs=SEVEN_ENVS
    ),
    "stackelberg-td/verdicts-batch4.md": paper_budget_compare(["stsac:sac"]),
    "stackelberg-td/verdicts-batch5-seven-envs.md": paper_budget_compare(
        ["stsac-zheng:sac"], envs=SEVEN_ENVS
    ),
    "stackelberg-td/verdicts-batch5.md": paper_budget_compare(["stsac-zheng:sac"]),
    # section 4's full comparison: every pair of the protocol, one file
    "stackelberg-td/verdicts.md": paper_budget_compare(
        [
            "std3-td:td3-live",
            "std3-td:td3",
            "sddpg-td:ddpg-live",
            "sddpg-td:ddpg",
            "stsac:sac",
            "stsac-zheng:sac",
            *ZHENG_DDPG_PAIRS,
            "ddpg-live:ddpg",
            "td3-live:td3",
        ]
    ),
    # Amendment 6's exploratory arms on Ant-v5 (stsac-zheng less its correction; sac at alpha 0.2)
    "stackelberg-td-ant-arms/verdicts.md": paper_budget_compare(
        [
            f"{NO_CORRECTION}:stsac-zheng",
            f"{NO_CORRECTION}:sac",
            f"{ALPHA_ONLY}:stsac-zheng",
            f"{ALPHA_ONLY}:sac",
            f"{ALPHA_ONLY}:{NO_CORRECTION}",
        ],
        envs="Ant-v5",
        more_folders=("stackelberg-td-ant-arms",),
    ),
}


def committed_copy(folder: str, dest: Path) -> None:
    """Copy the committed files of results/FOLDER (all of it outside a git checkout)."""
    try:
        listed = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z", f"results/{folder}"],
            capture_output=True,
            text=True,
        )
    except OSError:  # no git here
        listed = None
    if listed is None or listed.returncode != 0:  # not a git checkout: the folder as it is
        shutil.copytree(
            ROOT / "results" / folder, dest, ignore=shutil.ignore_patterns("checkpoint", "plots")
        )
        return
    prefix = f"results/{folder}/"
    for name in filter(None, listed.stdout.split("\0")):
        if "/plots/" in name:
            continue
        target = dest / name.removeprefix(prefix)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)


def committed_copies(folders: list[str], dest: Path) -> list[str]:
    """:func:`committed_copy` of each folder under ``dest``: their paths, in order."""
    for folder in folders:
        committed_copy(folder, dest / folder)
    return [str(dest / folder) for folder in folders]


@pytest.mark.parametrize("name", list(TABLES))
def test_a_committed_table_is_what_stackrl_table_writes(name, tmp_path):
    pytest.importorskip("rliable")
    folders, args = TABLES[name]
    copies = committed_copies(folders, tmp_path)
    out = tmp_path / "tables.md"
    assert main(["table", *copies, *args, "--out", str(out)]) == 0
    command = " ".join(["stackrl table", *(f"results/{f}" for f in folders), *args])
    assert out.read_text() == (ROOT / "results" / name).read_text(), (
        f"results/{name} is not what `stackrl table` writes now from the committed runs: "
        f"regenerate it with `{command} --out results/{name}` (uncommitted runs left out)"
    )


@pytest.mark.parametrize("name", list(VERDICTS))
def test_committed_verdicts_are_what_stackrl_compare_writes(name, tmp_path):
    pytest.importorskip("rliable")
    folders, args = VERDICTS[name]
    copies = committed_copies(folders, tmp_path)
    out = tmp_path / "verdicts.md"
    assert main(["compare", *copies, *args, "--out", str(out)]) == 0
    assert out.read_text() == (ROOT / "results" / name).read_text(), (
        f"results/{name} is not what `stackrl compare` writes now: regenerate it "
        f"(docs/reproduction/stackelberg-td.md gives the command)"
    )
