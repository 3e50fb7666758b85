"""`stackrl compare`: the decision rules on synthetic sweep folders with known numbers."""

from __future__ import annotations

import numpy as np
import pytest

from stackrl.algos.config import ConfigError
from stackrl.cli import main
from stackrl.experiments.compare import compare_sweeps, difference_ci, parse_pair
from tests.experiments.test_report import write_run

# Two folders, as for the Stackelberg report: the base in one, the methods in the other.
BASE = {"EnvA-v0": [100, 110, 90], "EnvB-v0": [-10, -12, -8], "EnvC-v0": [50, 51, 49]}
METHODS = {
    # ahead on A, level on B (the same returns), behind on C: no verdict of "pays off"
    "x": {"EnvA-v0": [200, 210, 190], "EnvB-v0": [-10, -12, -8], "EnvC-v0": [10, 11, 9]},
    # ahead everywhere, normalised 1.2-2.1: beats, pays off
    "y": {"EnvA-v0": [200, 210, 190], "EnvB-v0": [0, 1, -1], "EnvC-v0": [60, 61, 59]},
}
RANDOM = {"EnvA-v0": 0.0, "EnvB-v0": -50.0, "EnvC-v0": 0.0}


@pytest.fixture
def roots(tmp_path):
    base, new = tmp_path / "base", tmp_path / "new"
    for env, finals in BASE.items():
        for seed, final in enumerate(finals):
            write_run(base / env / "td3" / f"seed-{seed}", final)
    for algo, envs in METHODS.items():
        for env, finals in envs.items():
            for seed, final in enumerate(finals):
                write_run(new / env / algo / f"seed-{seed}", final)
    write_run(new / "EnvA-v0" / "x" / "seed-9", 1e6, steps=[1000, 2000])  # interrupted
    lines = ["env,random_return"] + [f"{e},{v}" for e, v in RANDOM.items()]
    (base / "random_returns.csv").write_text("\n".join(lines) + "\n")
    return base, new


def summary(text, method, base):
    line = next(ln for ln in text.splitlines() if ln.startswith(f"| {method} | {base} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_verdicts_follow_the_rules(roots):
    text = compare_sweeps(list(roots), [("x", "td3"), ("y", "td3"), ("td3", "y")], reps=500)
    x = summary(text, "x", "td3")
    assert x[3] == "level" and x[4] == "EnvA-v0" and x[5] == "EnvC-v0" and x[6] == "EnvB-v0"
    assert x[7] == "no"
    y = summary(text, "y", "td3")
    assert y[3] == "beats" and y[4] == "EnvA-v0, EnvB-v0, EnvC-v0" and y[5] == "–"
    assert y[7] == "yes"
    # y's IQM by hand: normalised finals 1.9-2.1 (A), 1.225-1.275 (B), 1.18-1.22 (C).
    norm = np.array([[2.0, 2.1, 1.9], [1.25, 1.275, 1.225], [1.2, 61 / 50, 59 / 50]]).T.ravel()
    lo, hi = np.percentile(norm, [25, 75])
    want = norm[(norm >= lo) & (norm <= hi)].mean()  # 9 values: the interquartile ones
    assert abs(float(y[2].split()[0]) - want) < 0.05
    back = summary(text, "td3", "y")
    assert back[3] == "worse" and back[5] == "EnvA-v0, EnvB-v0, EnvC-v0" and back[7] == "no"
    # Per environment: the means and the difference; the interrupted seed is left out.
    part = text.split("### x against td3", 1)[1]
    row = next(ln for ln in part.splitlines() if ln.startswith("| EnvA-v0 "))
    assert "200.0 ± 10.0 (n=3)" in row and "100.0 ± 10.0 (n=3)" in row and "| 100.0 [" in row
    assert "EnvA-v0/x/seed-9 (2000/4000)" in text


def test_the_difference_interval_moves_with_a_shift_and_is_symmetric_for_equal_samples():
    rng = np.random.default_rng(1)
    x, b = rng.normal(size=5), rng.normal(size=4)
    d, lo, hi = difference_ci(x, b, reps=1000)
    assert lo < d < hi and d == pytest.approx(x.mean() - b.mean())
    d2, lo2, hi2 = difference_ci(x + 3.0, b, reps=1000)
    assert (d2, lo2, hi2) == pytest.approx((d + 3.0, lo + 3.0, hi + 3.0))
    d0, lo0, hi0 = difference_ci(b, b, reps=4000)
    assert d0 == 0 and lo0 < 0 < hi0 and abs(lo0 + hi0) < 0.2 * (hi0 - lo0)
    assert difference_ci(np.full(3, 2.0), np.full(2, 1.0)) == (1.0, 1.0, 1.0)


def test_one_seed_gets_no_verdict(tmp_path, roots):
    base, new = roots
    write_run(new / "EnvD-v0" / "x" / "seed-0", 5.0)
    write_run(base / "EnvD-v0" / "td3" / "seed-0", 1.0)
    text = compare_sweeps([base, new], [("x", "td3")], reps=200)
    part = text.split("### x against td3", 1)[1]
    row = next(ln for ln in part.splitlines() if ln.startswith("| EnvD-v0 "))
    assert row.endswith("| n/a (needs 2 seeds each) |")
    assert "over 3," in summary(text, "x", "td3")[2]  # D is not in the aggregate


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--pair", "x"], "--pair='x': must be METHOD:BASE"),
        (["--pair", "x:x"], "--pair='x:x': must be METHOD:BASE"),
        (["--pair", "x:"], "--pair='x:': must be METHOD:BASE"),
        (["--pair", "z:td3"], "--pair=z:td3: z has no runs in"),
        ([], "no --pair given"),
        (["--pair", "x:td3", "--steps", "0"], "--steps=0: must be an integer >= 1"),
        (["--pair", "x:td3", "--reps", "5"], "--reps=5: must be an integer >= 10"),
    ],
)
def test_bad_input_exits_2_with_one_line(roots, capsys, args, needle):
    out = roots[1].parent / "verdicts.md"
    assert main(["compare", *map(str, roots), *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_a_run_folder_in_two_sweeps_is_refused(roots, tmp_path, capsys):
    base, new = roots
    write_run(new / "EnvA-v0" / "td3" / "seed-0", 1.0)
    assert main(["compare", str(base), str(new), "--pair", "x:td3"]) == 2
    assert "EnvA-v0/td3 has runs in both" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="not a folder"):
        compare_sweeps([tmp_path / "missing"], [("x", "td3")])
    assert parse_pair(" x : td3 ") == ("x", "td3")


def test_cli_writes_what_it_prints(roots, capsys, tmp_path):
    out = tmp_path / "v.md"
    args = ["compare", *map(str, roots), "--pair", "y:td3", "--reps", "100", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert printed == out.read_text() and "| y | td3 |" in printed
