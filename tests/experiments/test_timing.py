"""`stackrl time`: seconds per episode and the ratio to the reference, as CSV."""

from __future__ import annotations

import csv

from stackrl.cli import main


def test_time_writes_seconds_per_episode_and_ratios(tmp_path, capsys):
    out = tmp_path / "time.csv"
    args = [
        "time",
        "--algos",
        "ddpg,fsddpg+block_size=2",
        "--envs",
        "InvertedPendulum-v5",
        "--episodes",
        "1",
    ]
    assert main([*args, "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out)))
    # The reference (fsddpg) is added when not asked for, and first.
    assert [r["algo"] for r in rows] == ["fsddpg", "ddpg", "fsddpg+block_size=2"]
    assert float(rows[0]["ratio_to_fsddpg"]) == 1.0
    seconds = [float(r["seconds_per_episode"]) for r in rows]
    assert all(0.01 < s < 60 for s in seconds)
    assert all(float(r["ratio_to_fsddpg"]) > 0 for r in rows)
    assert float(rows[1]["ratio_to_fsddpg"]) == seconds[1] / seconds[0]
    assert "InvertedPendulum-v5" in capsys.readouterr().out


def test_time_rejects_bad_input(capsys):
    assert main(["time", "--algos", "nope", "--envs", "InvertedPendulum-v5"]) == 2
    assert "unknown algorithm 'nope'" in capsys.readouterr().err
    assert main(["time", "--algos", "ddpg+block_size=x", "--envs", "InvertedPendulum-v5"]) == 2
    assert "block_size='x' is not a int" in capsys.readouterr().err
    assert main(["time", "--algos", "ddpg+nofield=1", "--envs", "InvertedPendulum-v5"]) == 2
    assert main(["time", "--algos", "ddpg", "--envs", "X", "--episodes", "0"]) == 2
    assert main(["time", "--algos", "ddpg", "--envs", ""]) == 2


def test_time_reports_a_diverging_algorithm_and_times_the_others(tmp_path, monkeypatch, capsys):
    from stackrl.experiments import timing
    from stackrl.train.agent import TrainingDiverged

    def fake(algo, env, episodes, preset, **overrides):
        if overrides.get("block_size") == 4:
            raise TrainingDiverged("training diverged at step 2150: a parameter is NaN")
        return [0.5] * episodes

    monkeypatch.setattr(timing, "seconds_per_episode", fake)
    out = tmp_path / "t.csv"
    args = ["time", "--algos", "fsddpg+block_size=4,ddpg", "--envs", "E-v0", "--out", str(out)]
    assert main(args) == 0
    rows = {r["algo"]: r for r in csv.DictReader(open(out))}
    assert rows["fsddpg+block_size=4"]["seconds_per_episode"] == "nan"
    assert float(rows["ddpg"]["ratio_to_fsddpg"]) == 1.0
    assert "diverged" in capsys.readouterr().out
