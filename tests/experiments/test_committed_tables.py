"""The committed tables are what ``stackrl table`` writes from the committed runs.

The report quotes ``results/*/tables.md``; if the code that writes them changes (a new column,
a new seeding of the bootstrap) and the committed tables are not regenerated, the report and
the code disagree without anyone noticing. These folders are small and finished, so each is
regenerated here, from a copy, by the command that docs/reproduction/mujoco.md gives for it.
``results/mujoco`` itself is left out: it has runs in progress while a sweep goes on.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from stackrl.cli import main

RESULTS = Path(__file__).resolve().parents[2] / "results"
FOLDERS = [
    "mujoco-anchor",
    "mujoco-cosfix",
    "mujoco-saturation",
    "mujoco-hessian",
    "mujoco-hessian-15k",
]


@pytest.mark.parametrize("folder", FOLDERS)
def test_a_committed_table_is_what_stackrl_table_writes(folder, tmp_path):
    pytest.importorskip("rliable")
    source = RESULTS / folder
    copy = tmp_path / folder
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("checkpoint", "plots"))
    out = tmp_path / "tables.md"
    assert main(["table", str(copy), "--out", str(out)]) == 0
    written = out.read_text().replace(str(copy), str(Path("results") / folder))
    assert written == (source / "tables.md").read_text(), (
        f"results/{folder}/tables.md is not what `stackrl table results/{folder}` writes now: "
        f"regenerate it (docs/reproduction/mujoco.md lists the commands)"
    )
