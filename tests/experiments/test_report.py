"""`stackrl plot` and `stackrl table` on a synthetic sweep folder with known numbers."""

from __future__ import annotations

import itertools
import re
import warnings

import numpy as np
import pytest

from stackrl.algos.deterministic import Learner
from stackrl.cli import main
from stackrl.experiments.report import bootstrap_ci, load_sweep, table_sweep
from stackrl.train.logs import diagnostic_columns, progress_columns

PROGRESS_COLUMNS = progress_columns(Learner.metrics)
DIAGNOSTIC_COLUMNS = diagnostic_columns(Learner.metrics)

# env -> algo -> per-seed final returns; every curve rises linearly to its final value.
FINALS = {
    "EnvA-v0": {"td3": [100, 110, 90], "fstd3": [50, 60, 40], "ddpg": [200, 210, 190]},
    "EnvB-v0": {"td3": [-10, -12, -8], "fstd3": [-30, -30, -30], "ddpg": [-5, -6, -4]},
}
RANDOM = {"EnvA-v0": 0.0, "EnvB-v0": -50.0}
STEPS = [1000, 2000, 3000, 4000]


def write_run(path, final, steps=STEPS):
    path.mkdir(parents=True)
    rows = [",".join(PROGRESS_COLUMNS)]
    diag = [",".join(DIAGNOSTIC_COLUMNS)]
    for k, step in enumerate(steps):
        value = {c: 0.5 for c in PROGRESS_COLUMNS}
        value.update(step=step, eval_return_mean=final * (k + 1) / len(STEPS))
        rows.append(",".join(str(value[c]) for c in PROGRESS_COLUMNS))
        d = {c: 0.25 for c in DIAGNOSTIC_COLUMNS}
        d.update(step=step, cos_d_dpg=-0.9, d_norm=2.0, dpg_norm=1.0)
        diag.append(",".join(str(d[c]) for c in DIAGNOSTIC_COLUMNS))
    (path / "progress.csv").write_text("\n".join(rows) + "\n")
    (path / "diagnostics.csv").write_text("\n".join(diag) + "\n")


@pytest.fixture
def sweep(tmp_path):
    root = tmp_path / "sweep"
    for env, algos in FINALS.items():
        for algo, finals in algos.items():
            for seed, final in enumerate(finals):
                write_run(root / env / algo / f"seed-{seed}", final)
    # An interrupted run: drawn, but left out of the tables.
    write_run(root / "EnvA-v0" / "td3" / "seed-7", 1e6, steps=STEPS[:2])
    write_run(root / "EnvB-v0" / "td3" / "seed-8", -40 / 3, steps=STEPS[:3])  # last: -10
    (root / "EnvB-v0" / "td3" / "seed-8.log").write_text(
        "stackrl train: training diverged at step 3500: the DPG gradient is nan\n"
    )
    lines = ["env,random_return"] + [f"{e},{v}" for e, v in RANDOM.items()]
    (root / "random_returns.csv").write_text("\n".join(lines) + "\n")
    return root


def cell(table, section, env, col):
    """The cell of ``env`` under the algorithm in column ``col`` of a section."""
    part = table.split(section, 1)[1].split("###", 1)[0]
    lines = [ln for ln in part.splitlines() if ln.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    row = next(ln for ln in lines if ln.startswith(f"| {env} "))
    return [c.strip() for c in row.strip("|").split("|")][header.index(col)]


def test_table_final_best_iqm_and_incomplete(sweep):
    table = table_sweep(sweep, reps=500)
    # Final = last evaluation; best = max over evaluations: the same where curves rise to a
    # positive final value, the first evaluation (final / 4) where the final value is negative.
    assert cell(table, "### Final", "EnvA-v0", "td3").startswith("100.0 ± 10.0 ")
    assert cell(table, "### Final", "EnvA-v0", "ddpg").startswith("**200.0 ± 10.0 ")
    assert cell(table, "### Best", "EnvA-v0", "ddpg").startswith("**200.0 ± 10.0 ")
    assert cell(table, "### Final", "EnvB-v0", "ddpg").startswith("**-5.0 ± 1.0 ")
    assert cell(table, "### Final", "EnvB-v0", "td3").startswith("-10.0 ± 1.6 ")
    assert cell(table, "### Best", "EnvB-v0", "ddpg").startswith("**-1.2 ± 0.2 ")
    assert "n=3" in cell(table, "### Final", "EnvA-v0", "td3")
    # Interrupted: listed and left out. Diverged: counted with its last evaluation (-10 at
    # step 3000), and said so.
    assert "EnvA-v0/td3/seed-7 (2000/4000)" in table
    assert "n=4, 1 diverged" in cell(table, "### Final", "EnvB-v0", "td3")
    # A smaller budget cuts every run there: scored at step 2000 (final / 2), and the run
    # interrupted at 2000 now counts (1e6 / 2).
    short = table_sweep(sweep, steps=2000, reps=100)
    assert cell(short, "### Final", "EnvA-v0", "ddpg").startswith("100.0 ± 5.0 ")
    assert cell(short, "### Final", "EnvA-v0", "td3").startswith("**125037.5 ± ")
    assert "n=4" in cell(short, "### Final", "EnvA-v0", "td3")
    # Normalized by TD3 with the random return as 0: EnvA fstd3 (50-0)/100 = 0.5 ± 0.1,
    # EnvB fstd3 (-30+50)/(-10+50) = 0.5; so its IQM is 0.5 exactly. TD3's is 1.
    iqm = dict(re.findall(r"\| (\w+) \| ([\d.]+) \| \[", table.split("Aggregate IQM")[1]))
    assert float(iqm["fstd3"]) == pytest.approx(0.5, abs=1e-9)
    assert float(iqm["td3"]) == pytest.approx(1.0, abs=0.05)
    assert float(iqm["ddpg"]) > 1.5
    # Diagnostics: the synthetic runs log cos -0.9, |D| = 2 |∇θJ|, losses 0.25.
    diag = table.split("### Diagnostics")[1]
    assert "| EnvA-v0 | fstd3 | -0.9 | 2 | 0.25 | 0.25 | 0.25 |" in diag


def drop_columns(run, names):
    """Rewrite a run's diagnostics.csv without the columns ``names``."""
    diag = (run / "diagnostics.csv").read_text().splitlines()
    cols = {diag[0].split(",").index(n) for n in names}
    cut = [",".join(c for i, c in enumerate(ln.split(",")) if i not in cols) for ln in diag]
    (run / "diagnostics.csv").write_text("\n".join(cut) + "\n")


def test_one_seed_has_no_spread_and_older_runs_lack_the_saturation_column(sweep):
    run = sweep / "EnvA-v0" / "old" / "seed-0"
    write_run(run, 70)
    drop_columns(run, ["action_saturation"])  # logged since the column existed
    table = table_sweep(sweep, reps=200)
    assert cell(table, "### Final", "EnvA-v0", "old") == "70.0 (1 seed: no spread) n=1"
    assert "| EnvA-v0 | old | -0.9 | 2 | 0.25 | 0.25 | – |" in table.split("### Diagnostics")[1]


def test_a_family_that_logs_none_of_the_direction_metrics_gets_dashes(sweep):
    run = sweep / "EnvA-v0" / "plain" / "seed-0"
    write_run(run, 70)
    drop_columns(run, ["cos_d_dpg", "d_norm", "dpg_norm", "critic_residual"])
    table = table_sweep(sweep, reps=200)
    assert "| EnvA-v0 | plain | – | – | 0.25 | – | 0.25 |" in table.split("### Diagnostics")[1]
    plots = sweep / "plots"
    assert main(["plot", str(sweep), "--envs", "EnvA-v0", "--out", str(plots)]) == 0
    assert (plots / "EnvA-v0_diagnostics.png").stat().st_size > 0


def test_an_ablation_run_on_fewer_environments_gets_its_own_iqm_table(sweep):
    for seed, final in enumerate([25, 30, 20]):  # EnvA only: (final - 0) / 100
        write_run(sweep / "EnvA-v0" / "ablation" / f"seed-{seed}", final)
    table = table_sweep(sweep, reps=200)
    parts = table.split("### Aggregate IQM")[1:]
    assert len(parts) == 2
    main_part, ablation_part = parts
    # The main table still aggregates over both environments, without the ablation.
    assert "2 environments," in main_part and "| ablation |" not in main_part
    assert "Environments in this IQM: EnvA-v0, EnvB-v0" in main_part
    assert "1 environments," in ablation_part
    assert "Environments in this IQM: EnvA-v0\n" in ablation_part + "\n"
    iqm = dict(re.findall(r"\| (\w+) \| ([\d.]+) \| \[", ablation_part.split("###")[0]))
    assert set(iqm) == {"td3", "ablation"}  # the baseline is in every table
    assert float(iqm["ablation"]) == pytest.approx(0.25, abs=1e-9)


def test_runs_that_diverged_before_their_first_evaluation_are_listed_not_dropped(sweep, tmp_path):
    for seed in range(2):  # EnvA "early": both seeds NaN at step 3400, no evaluation row
        run = sweep / "EnvA-v0" / "early" / f"seed-{seed}"
        write_run(run, 0.0, steps=[])
        (run.parent / f"seed-{seed}.log").write_text(
            "stackrl train: training diverged at step 3400: a parameter is NaN or Inf\n"
        )
    # One td3 seed of EnvB did too: its cell says so beside the scored seeds.
    write_run(sweep / "EnvB-v0" / "td3" / "seed-9", 0.0, steps=[])
    (sweep / "EnvB-v0" / "td3" / "seed-9.log").write_text(
        "stackrl train: training diverged at step 900: the critic loss is nan\n"
    )
    # A run that just started (no evaluation, no divergence) is still not shown.
    write_run(sweep / "EnvA-v0" / "started" / "seed-0", 0.0, steps=[])
    table = table_sweep(sweep, reps=100)
    assert (
        cell(table, "### Final", "EnvA-v0", "early") == "none scored: 2 diverged before evaluating"
    )
    assert "1 more diverged before evaluating" in cell(table, "### Final", "EnvB-v0", "td3")
    assert "started" not in table
    tail = table.split("Diverged before their first evaluation")[1]
    assert "EnvA-v0/early/seed-0 (training diverged at step 3400)" in tail
    assert "EnvB-v0/td3/seed-9 (training diverged at step 900)" in tail
    # Plots skip what has no evaluation instead of failing.
    from stackrl.experiments.report import plot_sweep

    assert plot_sweep(sweep, tmp_path / "plots")
    # The scan that --envs uses agrees with the load: an environment whose only run diverged
    # before evaluating is there; one whose only run just started is not.
    from stackrl.experiments.report import load_sweep, sweep_envs

    write_run(sweep / "EnvE-v0" / "td3" / "seed-0", 0.0, steps=[])
    (sweep / "EnvE-v0" / "td3" / "seed-0.log").write_text(
        "stackrl train: training diverged at step 700: the critic loss is nan\n"
    )
    write_run(sweep / "EnvF-v0" / "td3" / "seed-0", 0.0, steps=[])
    # A blank line before the first row is skipped by both, as csv.DictReader skips it.
    header, *rows = (sweep / "EnvA-v0" / "td3" / "seed-0" / "progress.csv").read_text().split("\n")
    (sweep / "EnvG-v0" / "td3" / "seed-0").mkdir(parents=True)
    (sweep / "EnvG-v0" / "td3" / "seed-0" / "progress.csv").write_text(
        "\n".join([header, "", *rows])
    )
    expected = ["EnvA-v0", "EnvB-v0", "EnvE-v0", "EnvG-v0"]
    assert sweep_envs(sweep) == sorted(load_sweep(sweep)) == expected


def test_the_table_is_the_same_every_time_and_leaves_numpy_global_state_alone(sweep):
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = table_sweep(sweep, reps=300)
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    np.random.seed(7)  # another global state must not change the intervals
    assert table_sweep(sweep, reps=300) == first


def test_the_table_prints_no_warning_from_the_bootstrap_library(sweep):
    # rliable hands arch a RandomState, which arch 7 deprecates with a FutureWarning on every
    # interval: `stackrl table` printed it to every user, though nothing was wrong.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        table_sweep(sweep, reps=100)
    assert [str(w.message) for w in caught] == []


def test_the_plots_are_the_same_bytes_every_time(sweep, tmp_path):
    """Regenerating committed plots must not rewrite those whose data did not change."""
    from stackrl.experiments.report import plot_sweep

    first = {p.name: p.read_bytes() for p in plot_sweep(sweep, tmp_path / "a")}
    second = {p.name: p.read_bytes() for p in plot_sweep(sweep, tmp_path / "b")}
    assert any(name.endswith(".svg") for name in first)
    assert first.keys() == second.keys()
    assert [n for n in first if first[n] != second[n]] == []


def test_twelve_algorithms_get_twelve_distinct_colours():
    from stackrl.experiments.report import algo_colors

    for n in (3, 10, 12, 20):
        colors = algo_colors([f"a{i}" for i in range(n)])
        assert len({str(c) for c in colors.values()}) == n


def test_table_and_plot_from_the_cli(sweep, tmp_path, capsys):
    out = tmp_path / "tables.md"
    assert main(["table", str(sweep), "--reps", "200", "--out", str(out)]) == 0
    assert capsys.readouterr().out == out.read_text()
    plots = tmp_path / "plots"
    assert main(["plot", str(sweep), "--out", str(plots)]) == 0
    names = sorted(p.name for p in plots.iterdir())
    for stem in ["EnvA-v0", "EnvB-v0", "EnvA-v0_diagnostics", "EnvB-v0_diagnostics", "all_envs"]:
        assert f"{stem}.png" in names and f"{stem}.svg" in names
    assert all(p.stat().st_size > 5000 for p in plots.iterdir())
    # A folder of sweeps: one section (and one plot folder) per sweep.
    (tmp_path / "all").mkdir()
    sweep.rename(tmp_path / "all" / "mujoco")
    write_run(tmp_path / "all" / "other" / "EnvC-v0" / "td3" / "seed-0", 5.0)
    (tmp_path / "all" / "other" / "random_returns.csv").write_text("env,random_return\nEnvC-v0,0\n")
    capsys.readouterr()
    assert main(["table", str(tmp_path / "all"), "--reps", "50"]) == 0
    text = capsys.readouterr().out
    assert f"## {tmp_path / 'all' / 'mujoco'}" in text and "| EnvC-v0 |" in text
    assert main(["plot", str(tmp_path / "all"), "--out", str(tmp_path / "p2")]) == 0
    assert (tmp_path / "p2" / "other" / "EnvC-v0.svg").exists()
    assert (tmp_path / "p2" / "mujoco" / "EnvB-v0.png").exists()
    # Bad input: a clear error, exit 2.
    assert main(["table", str(tmp_path / "missing")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["table", str(tmp_path / "empty")]) == 2
    assert "no runs found" in capsys.readouterr().err
    assert main(["table", str(tmp_path / "all" / "other"), "--steps", "99999"]) == 2


def test_a_folder_whose_only_runs_are_not_seed_numbers_is_not_a_sweep(tmp_path, capsys):
    # seed-old/ is no run of a sweep (only seed-<number> is), so this is no sweep folder:
    # the table says "no runs found" instead of treating it as an empty sweep.
    write_run(tmp_path / "odd" / "EnvA-v0" / "td3" / "seed-old", 1.0)
    assert main(["table", str(tmp_path / "odd")]) == 2
    assert "no runs found" in capsys.readouterr().err
    # Beside a real sweep, such a folder is passed over, not given a section of its own.
    write_run(tmp_path / "odd" / "EnvA-v0" / "td3" / "seed-0", 1.0)
    (tmp_path / "all").mkdir()
    (tmp_path / "odd").rename(tmp_path / "all" / "real")
    (tmp_path / "all" / "real" / "random_returns.csv").write_text("env,random_return\nEnvA-v0,0\n")
    write_run(tmp_path / "all" / "stray" / "EnvA-v0" / "td3" / "seed-x", 2.0)
    assert main(["table", str(tmp_path / "all"), "--reps", "50"]) == 0
    text = capsys.readouterr().out
    assert f"## {tmp_path / 'all' / 'real'}" in text and "stray" not in text


def test_load_sweep_and_bootstrap(sweep):
    data = load_sweep(sweep)
    assert sorted(data) == ["EnvA-v0", "EnvB-v0"]
    assert [r.seed for r in data["EnvA-v0"]["td3"]] == [0, 1, 2, 7]
    assert data["EnvB-v0"]["td3"][-1].diverged.startswith("training diverged at step 3500")
    assert not data["EnvB-v0"]["td3"][0].diverged
    lo, hi = bootstrap_ci(np.array([1.0, 2.0, 3.0, 4.0]))
    # The exact percentile interval over all 4^4 resamples of the mean is (1.5, 3.5); the
    # sample means move in steps of 0.25. Percentiles of the raw values would give
    # (1.075, 3.925).
    exact = np.percentile(
        [np.mean(c) for c in itertools.product([1, 2, 3, 4], repeat=4)], [2.5, 97.5]
    )
    assert abs(lo - exact[0]) <= 0.25 and abs(hi - exact[1]) <= 0.25, (lo, hi, exact)
    assert bootstrap_ci(np.array([5.0])) == (5.0, 5.0)


def test_an_algorithm_with_fewer_scored_seeds_does_not_cut_the_others_in_its_iqm_table(sweep):
    # "thin" has 3 seeds on EnvA but only seed 0 scored on EnvB: it is aggregated over its
    # 1 seed; td3, fstd3 and ddpg keep all 3 (before, every row was cut to 1 seed).
    for seed, final in enumerate([50, 60, 40]):
        write_run(sweep / "EnvA-v0" / "thin" / f"seed-{seed}", final)
    write_run(sweep / "EnvB-v0" / "thin" / "seed-0", -30)
    part = table_sweep(sweep, reps=200).split("### Aggregate IQM")[1].split("###")[0]
    rows = {
        m[0]: (float(m[1]), m[2])
        for m in re.findall(r"\| (\w+) \| ([-\d.]+) \| \[[^]]+\] \| ([^|]+) \|", part)
    }
    # td3 has a 4th, diverged seed on EnvB (seed-8): its lowest 3 seeds are used.
    assert rows["td3"][1].strip() == "3 (its lowest; 3-4 scored)"
    assert rows["fstd3"][1].strip() == "3"
    assert rows["thin"][1].strip() == "1 (its lowest; 1-3 scored)"
    assert rows["fstd3"][0] == pytest.approx(0.5, abs=1e-9)
    # ddpg keeps its 3 seeds: IQM of EnvA (2.0, 2.1, 1.9) and EnvB (1.125, 1.1, 1.15) is
    # 1.54375; cut to seed 0 it would be 1.5625.
    assert rows["ddpg"][0] == pytest.approx(1.544, abs=1e-3)
    # thin's seed 0: EnvA 50/100 = 0.5, EnvB (-30 + 50)/40 = 0.5.
    assert rows["thin"][0] == pytest.approx(0.5, abs=1e-9)


def test_envs_selects_environments_and_a_name_without_runs_is_refused(sweep, tmp_path, capsys):
    table = table_sweep(sweep, reps=100, envs=["EnvA-v0"])
    assert "| EnvA-v0 |" in table and "EnvB-v0" not in table
    assert "1 environments," in table.split("### Aggregate IQM")[1]
    out = tmp_path / "t.md"
    assert main(["table", str(sweep), "--envs", "EnvB-v0", "--reps", "50", "--out", str(out)]) == 0
    assert "| EnvB-v0 |" in out.read_text() and "| EnvA-v0 |" not in out.read_text()
    # Over a folder of sweeps, each keeps what it has of the names; one with none is skipped.
    other = sweep.parent / "other"
    write_run(other / "EnvC-v0" / "td3" / "seed-0", 1.0)
    (other / "random_returns.csv").write_text("env,random_return\nEnvC-v0,0.0\n")
    capsys.readouterr()
    assert main(["table", str(sweep.parent), "--envs", "EnvC-v0,EnvA-v0", "--reps", "50"]) == 0
    text = capsys.readouterr().out
    assert "| EnvC-v0 |" in text and "| EnvA-v0 |" in text and "| EnvB-v0 |" not in text
    plots = main(["plot", str(sweep), "--envs", "EnvA-v0", "--out", str(tmp_path / "p")])
    assert plots == 0
    drawn = {p.name for p in (tmp_path / "p").iterdir()}
    assert "EnvA-v0.png" in drawn and "EnvB-v0.png" not in drawn
    # A name with no runs, or whose only run has no evaluation yet: an error that names what
    # is there, and nothing written.
    write_run(sweep / "EnvD-v0" / "td3" / "seed-0", 0.0, steps=[])  # just started
    written = out.read_text()
    for envs in ("Nope-v0", "EnvD-v0", "EnvA-v0,EnvD-v0,EnvD-v0"):
        assert main(["table", str(sweep), "--envs", envs, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "no run with an evaluation yet" in err and "EnvA-v0, EnvB-v0" in err
        assert "EnvD-v0, EnvD-v0" not in err
    assert out.read_text() == written
    # plot: --envs picks from a sweep, so not for one run, and needs its own --out.
    assert main(["plot", str(sweep / "EnvA-v0" / "td3" / "seed-0"), "--envs", "EnvA-v0"]) == 2
    assert "not from one run" in capsys.readouterr().err
    assert main(["plot", str(sweep), "--envs", "EnvA-v0"]) == 2
    assert "--envs and --algos need --out" in capsys.readouterr().err
    assert not (sweep / "plots").exists()


def test_an_algorithms_iqm_interval_does_not_depend_on_the_other_algorithms(sweep):
    # Each algorithm's stratified-bootstrap interval is a function of its own scores: adding
    # another algorithm to the table (ddpg-ttsu, bootstrapped before fstd3) or a seed to
    # another (ddpg, before fstd3 too) leaves it as it was. rliable draws every algorithm
    # from one global stream, so before, an interval moved with what was drawn before it.
    def intervals():
        part = table_sweep(sweep, reps=300).split("### Aggregate IQM")[1].split("###")[0]
        return dict(re.findall(r"\| ([\w-]+) \| [-\d.]+ \| (\[[^]]+\]) \|", part))

    before = intervals()
    assert set(before) == {"td3", "fstd3", "ddpg"}
    for seed, finals in enumerate([(150, -20), (160, -25), (140, -15), (155, -22)]):
        for env, final in zip(FINALS, finals, strict=True):
            write_run(sweep / env / "ddpg-ttsu" / f"seed-{seed}", final)
    for env, final in zip(FINALS, (205, -5.5), strict=True):
        write_run(sweep / env / "ddpg" / "seed-3", final)
    after = intervals()
    assert set(after) == {"td3", "fstd3", "ddpg", "ddpg-ttsu"}
    assert after["td3"] == before["td3"] and after["fstd3"] == before["fstd3"]
    assert after["ddpg"] != before["ddpg"]  # its own scores changed: so may its interval


def _split_sweep(sweep, tmp_path):
    """The fixture's ddpg runs moved into a second folder (no random_returns.csv there)."""
    import shutil

    other = tmp_path / "other"
    for env in FINALS:
        shutil.move(str(sweep / env / "ddpg"), str(other / env / "ddpg"))
    return other


def test_several_sweep_folders_merge_into_the_table_of_one(sweep, tmp_path, capsys):
    whole = table_sweep(sweep, reps=200)
    other = _split_sweep(sweep, tmp_path)
    assert table_sweep([sweep, other], reps=200) == whole
    # R_random is read from the folder that has it, whichever comes first
    assert table_sweep([other, sweep], reps=200) == whole
    out = tmp_path / "t.md"
    args = ["table", str(sweep), str(other), "--reps", "200", "--out", str(out)]
    assert main(args) == 0 and out.read_text() == whole == capsys.readouterr().out
    # --envs picks from the merge; --algos keeps the baseline (its IQM needs it)
    part = table_sweep([sweep, other], reps=200, envs=["EnvB-v0"], algos=["ddpg"])
    header = next(ln for ln in part.splitlines() if ln.startswith("| environment |"))
    assert header == "| environment | ddpg | td3 |" and "EnvA-v0" not in part
    assert cell(part, "### Final", "EnvB-v0", "ddpg") == cell(whole, "### Final", "EnvB-v0", "ddpg")
    # bad input: one line each, nothing written over
    written = out.read_text()
    for bad, needle in (
        (["--algos", "sac"], "--algos: sac: no runs in"),
        (["--algos", ","], "--algos=',': give one algorithm name or more"),
        (["--unscored", "zero"], "--unscored='zero': must be one of random, drop"),
        (["--envs", "EnvZ-v0"], "EnvZ-v0: no run with an evaluation yet in"),
    ):
        assert main([*args, *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err, err
    assert main(["table", str(tmp_path), str(other), "--out", str(out)]) == 2
    assert "not a sweep folder (a run, or a folder of sweeps); to merge" in capsys.readouterr().err
    (other / "EnvA-v0" / "td3" / "seed-0").mkdir(parents=True)
    (other / "EnvA-v0" / "td3" / "seed-0" / "progress.csv").write_text(
        (sweep / "EnvA-v0" / "td3" / "seed-0" / "progress.csv").read_text()
    )
    assert main(["table", str(sweep), str(other), "--out", str(out)]) == 2
    assert "EnvA-v0/td3 has runs in both" in capsys.readouterr().err
    assert out.read_text() == written


def test_unscored_random_scores_a_run_with_no_evaluation_at_the_random_return(sweep):
    import shutil

    from scipy.stats import trim_mean

    for seed in range(3):  # fstd3 on EnvB diverged before evaluating on every seed
        run = sweep / "EnvB-v0" / "fstd3" / f"seed-{seed}"
        shutil.rmtree(run)
        write_run(run, 0.0, steps=[])
        diagnostics = sweep / "EnvA-v0" / "fstd3" / "seed-0" / "diagnostics.csv"
        shutil.copy(diagnostics, run)  # it logged intervals before it diverged
        (run.parent / f"seed-{seed}.log").write_text(
            f"stackrl train: training diverged at step {100 + seed}: the critic loss is nan\n"
        )
    dropped = table_sweep(sweep, reps=200)
    assert cell(dropped, "### Final", "EnvB-v0", "fstd3") == (
        "none scored: 3 diverged before evaluating"
    )
    table = table_sweep(sweep, reps=200, unscored_as="random")
    for section in ("### Final", "### Best"):  # R_random on EnvB is -50
        assert cell(table, section, "EnvB-v0", "fstd3") == (
            "-50.0 ± 0.0 [-50.0, -50.0] n=3, 3 diverged (3 before evaluating, at R_random)"
        )
    assert "(scored as the random policy's return; where they stopped)" in table
    # fstd3 is now in the two-environment IQM: EnvA 50/60/40 over td3's 100, EnvB at 0
    iqm = table.split("### Aggregate IQM")[1]
    assert "2 environments" in iqm
    row = next(ln for ln in iqm.splitlines() if ln.startswith("| fstd3 |"))
    want = trim_mean([0.5, 0.6, 0.4, 0.0, 0.0, 0.0], 0.25)
    assert row.startswith(f"| fstd3 | {want:.3f} |")
    # and the table without it has fstd3 on EnvA only
    assert "| fstd3 |" in dropped.split("1 environments")[1]
    # a stand-in logs no diagnostics: it is not a complete seed
    assert "| EnvB-v0 | fstd3 |" not in table.split("### Diagnostics")[1]


def test_algos_picks_columns_without_changing_which_runs_count(sweep, tmp_path, capsys):
    # one ddpg run went on to 5000 steps: the budget of EnvA is 5000 whatever is shown
    write_run(sweep / "EnvA-v0" / "ddpg" / "seed-5", 300.0, steps=[*STEPS, 5000])
    whole = table_sweep(sweep, reps=200)
    part = table_sweep(sweep, reps=200, algos=["fstd3"])
    assert cell(whole, "### Final", "EnvA-v0", "td3") == "–"  # incomplete at 5000
    assert "| EnvA-v0 |" not in part  # nothing shown is complete there: no row
    assert "EnvA-v0/td3/seed-0 (4000/5000)" in part and "EnvA-v0/fstd3/seed-0 (4000/5000)" in part
    for algo in ("td3", "fstd3"):  # the same cells (bold marks the best of those shown)
        shown = cell(part, "### Final", "EnvB-v0", algo).strip("*")
        assert shown == cell(whole, "### Final", "EnvB-v0", algo).strip("*")
    assert "ddpg" not in part
    # a folder of sweeps: a table of each sweep with one of the algorithms, the rest skipped
    other = tmp_path / "other"
    write_run(other / "EnvC-v0" / "sac" / "seed-0", 1.0)
    (other / "random_returns.csv").write_text("env,random_return\nEnvC-v0,0.0\n")
    assert main(["table", str(tmp_path), "--algos", "fstd3", "--reps", "50"]) == 0
    text = capsys.readouterr().out
    assert f"## {sweep}" in text and "## " + str(other) not in text and "sac" not in text
    assert main(["table", str(tmp_path), "--algos", "sac", "--reps", "50"]) == 0
    assert f"## {other}" in capsys.readouterr().out
    assert main(["table", str(tmp_path), "--algos", "nope", "--reps", "50"]) == 2
    assert "--algos: nope: no runs in the sweeps under" in capsys.readouterr().err


def test_random_returns_of_takes_each_environment_from_the_first_file_that_has_it(
    sweep, tmp_path, monkeypatch
):
    from stackrl.experiments import report

    first, second = tmp_path / "first", tmp_path / "second"
    write_run(first / "EnvA-v0" / "td3" / "seed-0", 1.0)
    write_run(second / "EnvC-v0" / "td3" / "seed-0", 1.0)
    (first / "random_returns.csv").write_text("env,random_return\nEnvA-v0,0.0\n")
    (second / "random_returns.csv").write_text("env,random_return\nEnvA-v0,20.0\nEnvB-v0,-5.0\n")
    before = (first / "random_returns.csv").read_text()
    for envs in (["EnvA-v0"], ["EnvA-v0", "EnvB-v0"], ["EnvB-v0", "EnvA-v0"]):
        want = {"EnvA-v0": 0.0, "EnvB-v0": -5.0}
        assert report.random_returns_of([first, second], envs) == {e: want[e] for e in envs}
    # one that no file has is computed into the file of the folder with its runs
    monkeypatch.setattr(report, "random_returns", lambda envs: {e: 7.0 for e in envs})
    assert report.random_returns_of([first, second], ["EnvC-v0"]) == {"EnvC-v0": 7.0}
    assert (first / "random_returns.csv").read_text() == before
    assert "EnvC-v0,7.0" in (second / "random_returns.csv").read_text()
    # and --envs over several folders skips a folder without any of them
    table = table_sweep([sweep, second], reps=50, envs=["EnvA-v0"])
    assert "| EnvA-v0 |" in table and "EnvC-v0" not in table


def test_plot_merges_several_sweep_folders_and_picks_algorithms(sweep, tmp_path, capsys):
    other = _split_sweep(sweep, tmp_path)
    out = tmp_path / "merged"
    args = ["plot", str(sweep), str(other), "--out", str(out)]
    assert main([*args, "--algos", "ddpg,td3", "--envs", "EnvA-v0"]) == 0
    drawn = sorted(p.name for p in out.iterdir())
    assert drawn == [
        "EnvA-v0.png", "EnvA-v0.svg", "EnvA-v0_diagnostics.png", "EnvA-v0_diagnostics.svg",
        "all_envs.png", "all_envs.svg",
    ]  # fmt: skip
    svg = (out / "EnvA-v0.svg").read_text()
    assert "ddpg (n=3)" in svg and "td3 (n=" in svg and "fstd3" not in svg  # from both folders
    capsys.readouterr()
    for bad, needle in (
        (["plot", str(sweep), str(other)], "several sweep folders need --out"),
        ([*args, "--algos", "sac"], "--algos: sac: no runs in"),
        (["plot", str(tmp_path), str(other), "--out", str(out)], "a folder of sweeps); to merge"),
        (["plot", str(sweep / "EnvA-v0"), str(other), "--out", str(out)], "no runs found"),
        (["plot", str(sweep / "EnvA-v0" / "td3" / "seed-0"), str(other), "--out", str(out)],
         "not a sweep folder (a run, or"),
    ):  # fmt: skip
        assert main(bad) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err, err


def test_a_folder_of_sweeps_with_algos_draws_and_tables_the_sweeps_that_have_them(
    sweep, tmp_path, capsys
):
    other = tmp_path / "other"  # sac on EnvC only; a td3 run on EnvA that has just started
    write_run(other / "EnvC-v0" / "sac" / "seed-0", 1.0)
    write_run(other / "EnvA-v0" / "td3" / "seed-0", 0.0, steps=[])
    (other / "random_returns.csv").write_text("env,random_return\nEnvC-v0,0.0\n")
    out = tmp_path / "plots"
    assert main(["plot", str(tmp_path), "--algos", "fstd3", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["sweep"]  # other has no fstd3 run
    capsys.readouterr()
    # --envs and --algos together: other's sac is on EnvC, not EnvA, and its td3 on EnvA has
    # nothing to show yet, so other is skipped, not an error
    for command in ("plot", "table"):
        args = [command, str(tmp_path), "--envs", "EnvA-v0", "--algos", "td3"]
        assert main([*args, "--out", str(tmp_path / f"{command}-a")]) == 0
        assert str(other) not in capsys.readouterr().out
    # a name that no sweep has (on the environments picked) is refused, before any output
    for command in ("plot", "table"):
        target = tmp_path / f"{command}-b"
        for bad in (["--algos", "fstd3,fstd4"], ["--envs", "EnvA-v0", "--algos", "sac"]):
            assert main([command, str(tmp_path), *bad, "--out", str(target)]) == 2
            err = capsys.readouterr().err.strip()
            assert "no runs in the sweeps under" in err and "\n" not in err, err
        assert not target.exists()
