"""`stackrl compare`: the decision rules on synthetic sweep folders with known numbers."""

from __future__ import annotations

import shutil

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
    assert row.endswith("| not judged (x: 1 scored seed; td3: 1 scored seed) |")
    assert summary(text, "x", "td3")[3] == "n/a (not judged: EnvD-v0)"  # no aggregate
    text = compare_sweeps([base, new], [("x", "td3")], reps=200, envs=["EnvA-v0", "EnvB-v0"])
    assert "over 2 environments" in summary(text, "x", "td3")[2] and "EnvD" not in text


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--pair", "x"], "--pair='x': must be METHOD:BASE"),
        (["--pair", "x:x"], "--pair='x:x': must be METHOD:BASE"),
        (["--pair", "x:"], "--pair='x:': must be METHOD:BASE"),
        (["--pair", "z:td3"], "--pair=z:td3: z has no runs in"),
        ([], "no --pair given"),
        (["--pair", "x : x"], "--pair='x : x': must be METHOD:BASE"),
        (["--pair", "x:td3", "--pair", "x:td3"], "--pair=x:td3 is given twice"),
        (["--pair", "x:td3", "--envs", "EnvZ-v0"], "--envs: EnvZ-v0: no run with an evaluation"),
        (["--pair", "x:td3", "--envs", ","], "--envs=',': give one environment id or more"),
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


def test_no_aggregate_keeps_the_per_environment_verdicts_and_draws_nothing_over_them(roots, capsys):
    # y beats td3 and pays off with the aggregate; without it, the same rows and no verdict.
    with_it = compare_sweeps(list(roots), [("y", "td3")], reps=300)
    y = summary(with_it, "y", "td3")
    assert y[3] == "beats" and y[7] == "yes"
    without = compare_sweeps(list(roots), [("y", "td3")], reps=300, aggregate=False)
    y = summary(without, "y", "td3")
    assert y[2] == "–" and y[3] == "not drawn (per environment only)" and y[7] == "not drawn"
    assert y[4] == "EnvA-v0, EnvB-v0, EnvC-v0" and y[5] == "–"
    assert without.split("### y against td3", 1)[1] == with_it.split("### y against td3", 1)[1]
    args = ["compare", *map(str, roots), "--pair", "y:td3", "--reps", "300", "--no-aggregate"]
    assert main(args) == 0 and capsys.readouterr().out == without


def test_beating_overall_with_one_environment_behind_does_not_pay_off(roots):
    # z is far ahead on A and B and a little behind on C: it beats td3, but does not pay off.
    base, new = roots
    for env, finals in {"EnvA-v0": [400, 410, 390], "EnvB-v0": [30, 31, 29]}.items():
        for seed, final in enumerate(finals):
            write_run(new / env / "z" / f"seed-{seed}", final)
    for seed, final in enumerate([45, 46, 44]):
        write_run(new / "EnvC-v0" / "z" / f"seed-{seed}", final)
    z = summary(compare_sweeps([base, new], [("z", "td3")], reps=500), "z", "td3")
    assert z[3] == "beats" and z[5] == "EnvC-v0" and z[7] == "no"


def test_the_difference_interval_has_the_width_of_a_95_percent_interval():
    # For a large sample the percentile bootstrap of a mean is the normal interval:
    # half-width 1.96 s / sqrt(n) (a 50% interval would be 0.67 s / sqrt(n)).
    x = np.random.default_rng(2).normal(size=400)
    d, lo, hi = difference_ci(x, np.zeros(3), reps=4000)
    want = 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    assert (hi - lo) / 2 == pytest.approx(want, rel=0.1)
    assert (lo + hi) / 2 == pytest.approx(d, abs=0.2 * want)


def test_seeds_divergence_budget_and_a_base_below_random(roots):
    base, new = roots
    # EnvA: x has a fourth seed and td3 a run cut by --steps; EnvB: one x seed diverged
    # before evaluating (listed, and not scored); EnvC: td3 below random there.
    write_run(new / "EnvA-v0" / "x" / "seed-3", 205.0)
    write_run(new / "EnvB-v0" / "x" / "seed-5", 1.0, steps=[5000])
    (new / "EnvB-v0" / "x" / "seed-5.log").write_text(
        "stackrl train: training diverged at step 700: the critic loss is nan\n"
    )
    lines = ["env,random_return", "EnvA-v0,0.0", "EnvB-v0,-50.0", "EnvC-v0,60.0"]
    (new / "random_returns.csv").write_text("\n".join(lines) + "\n")
    (base / "random_returns.csv").unlink()  # R_random from the second folder
    text = compare_sweeps([base, new], [("x", "td3")], steps=4000, reps=300, unscored_as="drop")
    part = text.split("### x against td3", 1)[1]
    row_a = next(ln for ln in part.splitlines() if ln.startswith("| EnvA-v0 "))
    assert "201.2 ± 8.5 (n=4)" in row_a  # 200, 210, 190, 205
    assert "Diverged before their first evaluation (not scored): EnvB-v0/x/seed-5" in text
    x = summary(text, "x", "td3")
    assert "over 2 environments, 3 seeds (left out, the base not above random: EnvC-v0)" in x[2]
    assert x[5] == "EnvC-v0"  # still judged per environment
    # the same runs cut at 3000 steps: every curve is 3/4 of its final there
    cut = compare_sweeps([base, new], [("x", "td3")], steps=3000, reps=300)
    row = next(ln for ln in cut.split("### x against", 1)[1].splitlines() if "EnvA-v0" in ln)
    assert "150.9 ± 6.4 (n=4)" in row and "75.0 ± 7.5 (n=3)" in row


def test_both_algorithms_in_one_folder_and_a_non_finite_return(roots):
    base, new = roots
    (new / "random_returns.csv").write_text((base / "random_returns.csv").read_text())
    text = compare_sweeps([new], [("x", "y")], reps=200)
    assert summary(text, "x", "y")[5] == "EnvB-v0, EnvC-v0"  # x < y on B and C; A equal
    write_run(new / "EnvC-v0" / "y" / "seed-3", float("nan"))
    with pytest.raises(ConfigError, match="EnvC-v0/y/seed-3: its final evaluation return is nan"):
        compare_sweeps([new], [("x", "y")], reps=200)


def test_a_run_with_no_evaluation_scores_the_random_return_by_default(roots, capsys):
    base, new = roots
    # EnvB: three more x seeds diverged before evaluating; R_random there is -50.
    for seed in (3, 4, 5):
        write_run(new / "EnvB-v0" / "x" / f"seed-{seed}", 1.0, steps=[5000])
        (new / "EnvB-v0" / "x" / f"seed-{seed}.log").write_text(
            f"stackrl train: training diverged at step {600 + seed}: the critic loss is nan\n"
        )
    text = compare_sweeps([base, new], [("x", "td3")], steps=4000, reps=300)
    row = next(ln for ln in text.split("### x against", 1)[1].splitlines() if "EnvB-v0" in ln)
    assert "-30.0 ± 21.9 (n=6)" in row  # -10, -12, -8, -50, -50, -50
    assert row.endswith("| behind |")
    assert "over 3 environments, 3 seeds" in summary(text, "x", "td3")[2]
    assert (
        "Diverged before their first evaluation (scored as the random policy's return): "
        "EnvB-v0/x/seed-3 (training diverged at step 603), EnvB-v0/x/seed-4" in text
    )
    dropped = compare_sweeps([base, new], [("x", "td3")], steps=4000, reps=300, unscored_as="drop")
    row = next(ln for ln in dropped.split("### x against", 1)[1].splitlines() if "EnvB-v0" in ln)
    assert "-10.0 ± 2.0 (n=3)" in row and row.endswith("| level |")
    # every seed of an environment unscored: judged at R_random, not "not judged"
    shutil.rmtree(new / "EnvC-v0" / "x")
    for seed in (0, 1, 2):
        write_run(new / "EnvC-v0" / "x" / f"seed-{seed}", 1.0, steps=[5000])
        (new / "EnvC-v0" / "x" / f"seed-{seed}.log").write_text(
            "stackrl train: training diverged at step 10: the critic loss is nan\n"
        )
    text = compare_sweeps([base, new], [("x", "td3")], steps=4000, reps=300)
    row = next(ln for ln in text.split("### x against", 1)[1].splitlines() if "EnvC-v0" in ln)
    assert "| 0.0 ± 0.0 (n=3) |" in row and row.endswith("| behind |")
    # judged, so there is an aggregate: x's seeds 0-2, C's normalised to 0 (R_random is 0)
    from scipy.stats import trim_mean

    want = trim_mean([2.0, 2.1, 1.9, 1.0, 0.95, 1.05, 0.0, 0.0, 0.0], 0.25)
    assert summary(text, "x", "td3")[2].startswith(f"{want:.3f} [")
    assert (
        "n/a (not judged: EnvC-v0)"
        in summary(
            compare_sweeps([base, new], [("x", "td3")], steps=4000, reps=300, unscored_as="drop"),
            "x",
            "td3",
        )[3]
    )
    assert main(["compare", str(base), str(new), "--pair", "x:td3", "--unscored", "zero"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--unscored='zero': must be one of random, drop" in err and "\n" not in err


def _diverged_early(run_dir, step=500):
    write_run(run_dir, 1.0, steps=[5000])  # its evaluation lies past the budget of 4000
    run_dir.with_suffix(".log").write_text(
        f"stackrl train: training diverged at step {step}: the critic loss is nan\n"
    )


def test_stand_ins_take_their_seed_s_place_and_count_for_the_base_too(roots):
    from scipy.stats import trim_mean

    base, new = roots
    # u: on EnvA seed 0 diverged before evaluating and seeds 1-3 scored; 3 seeds elsewhere,
    # so the IQM takes seeds 0-2 everywhere: EnvA's R_random (0), 200 and 150, not 200-250.
    _diverged_early(new / "EnvA-v0" / "u" / "seed-0")
    for seed, final in zip((1, 2, 3), (200.0, 150.0, 250.0), strict=True):
        write_run(new / "EnvA-v0" / "u" / f"seed-{seed}", final)
    for env, finals in (("EnvB-v0", [-20, -30, -25]), ("EnvC-v0", [40, 45, 50])):
        for seed, final in enumerate(finals):
            write_run(new / env / "u" / f"seed-{seed}", float(final))
    # the base: one more EnvB seed that diverged before evaluating scores R_random (-50)
    _diverged_early(base / "EnvB-v0" / "td3" / "seed-3")
    text = compare_sweeps([base, new], [("u", "td3")], steps=4000, reps=300)
    part = text.split("### u against td3", 1)[1]
    row_b = next(ln for ln in part.splitlines() if ln.startswith("| EnvB-v0 "))
    assert "| -25.0 ± 5.0 (n=3) | -20.0 ± 20.1 (n=4) |" in row_b  # -10, -12, -8, -50
    row_a = next(ln for ln in part.splitlines() if ln.startswith("| EnvA-v0 "))
    assert "| 150.0 ± 108.0 (n=4) |" in row_a  # 0, 200, 150, 250
    units = {"EnvA-v0": 100.0, "EnvB-v0": -20.0 + 50.0, "EnvC-v0": 50.0}
    scores = [
        np.array([0.0, 200.0, 150.0]) / units["EnvA-v0"],
        (np.array([-20.0, -30.0, -25.0]) + 50.0) / units["EnvB-v0"],
        np.array([40.0, 45.0, 50.0]) / units["EnvC-v0"],
    ]
    want = trim_mean(np.concatenate(scores), 0.25)
    iqm = summary(text, "u", "td3")[2]
    assert iqm.startswith(f"{want:.3f} [") and "over 3 environments, 3 seeds" in iqm
    # left out instead, the base's EnvB mean is -10 and u's EnvA seeds are 1-3
    dropped = compare_sweeps([base, new], [("u", "td3")], steps=4000, reps=300, unscored_as="drop")
    scores = [
        np.array([200.0, 150.0, 250.0]) / 100.0,
        (np.array([-20.0, -30.0, -25.0]) + 50.0) / 40.0,
        np.array([40.0, 45.0, 50.0]) / 50.0,
    ]
    want = trim_mean(np.concatenate(scores), 0.25)
    assert summary(dropped, "u", "td3")[2].startswith(f"{want:.3f} [")
