"""benchmarks/saturation_returns.py on a synthetic sweep folder."""

from __future__ import annotations

from pathlib import Path

import pytest


def _run(root: Path, seed: int, returns, saturation, column: str = "action_saturation"):
    run = root / "Env-v0" / "algo" / f"seed-{seed}"
    run.mkdir(parents=True)
    rows = [f"{5000 * (i + 1)},{r}" for i, r in enumerate(returns)]
    (run / "progress.csv").write_text("step,eval_return_mean\n" + "\n".join(rows) + "\n")
    rows = [f"{1000 * (i + 1)},{s}" for i, s in enumerate(saturation)]
    (run / "diagnostics.csv").write_text(f"step,{column}\n" + "\n".join(rows) + "\n")


def test_it_pairs_each_evaluation_with_the_saturation_before_it(tmp_path, capsys, load_benchmark):
    (tmp_path / "random_returns.csv").write_text("env,random_return\nEnv-v0,5.0\n")
    # Seed 0: saturated before its first evaluation (2.0), off the bounds before its second (30).
    _run(tmp_path, 0, [2.0, 30.0], [1.0] * 5 + [0.0] * 5)
    # Seed 1: its window's mean (0.28; the median would be 0.1) before the first, 0.95 before
    # the second.
    _run(tmp_path, 1, [8.0, 2.0], [0.1, 0.1, 0.1, 0.9, 0.2] + [0.95] * 5)
    mod = load_benchmark("saturation_returns")
    assert mod.main([str(tmp_path), "--env", "Env-v0", "--algo", "algo"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "Env-v0 algo: 2 seeds, window 5000 steps"
    out = lines[1:]
    assert out[0].startswith("seed 0")
    assert "after > 90% saturated: 1 (return 2.0 to 2.0)" in out[0]
    assert "after < 10% saturated: 1 (1 above random)" in out[0]
    assert "after < 10% saturated: 0 (0 above random)" in out[1]
    assert "above random (5.0): 1 (saturation before them: median 0.0%, max 0.0%)" in out[0]
    assert "corr(saturation, return) -1.00" in out[0]
    assert "above random (5.0): 1 (saturation before them: median 28.0%, max 28.0%)" in out[1]
    assert out[2].startswith("pooled")
    assert "4 evaluations; after > 90% saturated: 2 (return 2.0 to 2.0)" in out[2]
    assert "above random (5.0): 2 (saturation before them: median 14.0%, max 28.0%)" in out[2]
    # A window of 1000 steps sees only the row at the evaluation's step, not the one 1000 before.
    assert mod.main([str(tmp_path), "--env", "Env-v0", "--algo", "algo", "--window", "1000"]) == 0
    out = capsys.readouterr().out.splitlines()[1:]
    assert "above random (5.0): 1 (saturation before them: median 0.0%, max 0.0%)" in out[0]
    assert "above random (5.0): 1 (saturation before them: median 20.0%, max 20.0%)" in out[1]
    # --random overrides the file.
    assert mod.main([str(tmp_path), "--env", "Env-v0", "--algo", "algo", "--random", "10"]) == 0
    assert "above random (10.0): 1 " in capsys.readouterr().out.splitlines()[3]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algo", "other"], "--algo=other: no runs of it on Env-v0; there are algo"),
        (["--algo", "algo", "--window", "0"], "--window=0: give a positive number of steps"),
        (["--algo", "algo", "--high", "2"], "--high=2.0: give a fraction from 0 to 1"),
        (["--algo", "algo", "--low", "-1"], "--low=-1.0: give a fraction from 0 to 1"),
        (["--algo", "algo"], "random_returns.csv has no Env-v0: give --random"),
    ],
)
def test_bad_input_exits_2_with_a_message(tmp_path, capsys, load_benchmark, args, message):
    _run(tmp_path, 0, [2.0], [1.0] * 5)
    mod = load_benchmark("saturation_returns")
    assert mod.main([str(tmp_path), "--env", "Env-v0", *args]) == 2
    assert message in capsys.readouterr().err


def test_a_run_without_the_saturation_column_is_named(tmp_path, capsys, load_benchmark):
    _run(tmp_path, 0, [2.0], [1.0] * 5, column="cos_d_dpg")
    mod = load_benchmark("saturation_returns")
    assert mod.main([str(tmp_path), "--env", "Env-v0", "--algo", "algo", "--random", "5"]) == 2
    assert "Env-v0/algo/seed-0: its diagnostics.csv has no action_saturation" in (
        capsys.readouterr().err
    )
