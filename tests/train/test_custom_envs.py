"""Bring-your-own environment: `module:Class`, `--env-kwargs`, Env instances and factories."""

from __future__ import annotations

import stackrl
from stackrl.cli import main
from tests.envs_for_tests import PointEnv
from tests.train.helpers import FAST, read_rows

SHORT = ["--preset", "paper", "--no-progress", "--no-tensorboard", "--steps", "500"]
SHORT += ["--start-steps", "200", "--update-after", "200", "--eval-every", "250"]
SHORT += ["--eval-episodes", "1"]


def test_module_class_with_kwargs_trains_500_steps(tmp_path):
    out = tmp_path / "run"
    env = ["--env", "tests.envs_for_tests:PointEnv", "--env-kwargs", '{"target": 0.5}']
    assert main(["train", "--algo", "fstd3", *SHORT, *env, "--out", str(out)]) == 0
    rows = read_rows(out / "progress.csv")
    assert [r["step"] for r in rows] == ["250", "500"]
    assert float(rows[-1]["eval_return_mean"]) < 0
    # The kwargs reach the environment, and with no time limit of its own it gets stackrl's
    # default TimeLimit(1000), which ends evaluation episodes.
    from stackrl.train.envs import make_env

    made = make_env("tests.envs_for_tests:PointEnv", '{"target": 0.5}')
    assert made.unwrapped.target == 0.5
    limits = []
    wrapper = made
    while hasattr(wrapper, "env"):
        limits += [wrapper._max_episode_steps] if hasattr(wrapper, "_max_episode_steps") else []
        wrapper = wrapper.env
    assert limits == [1000], limits


def test_factory_function_is_accepted(tmp_path):
    env = ["--env", "tests.envs_for_tests:make_point"]
    assert main(["train", *SHORT, *env, "--out", str(tmp_path / "run")]) == 0


def test_env_instance_and_factory_in_the_python_api():
    for env in (PointEnv(target=1.0), lambda: PointEnv(target=-1.0)):
        agent = stackrl.make("td3", env=env, seed=0, **{**FAST, "start_steps": 100})
        agent.learn(600)
        assert agent.step == 600 and agent.last_eval is not None


def test_bad_custom_env_specs_exit_2(tmp_path, capsys):
    cases = [
        (["--env", "no_such_module_xyz:Env"], "cannot import module"),
        (["--env", "tests.envs_for_tests:Nope"], "has no class or function"),
        (["--env", "tests.envs_for_tests:NotAnEnv"], "not a gymnasium.Env"),
        (["--env", "tests.envs_for_tests:PointEnv", "--env-kwargs", "{bad"], "--env-kwargs"),
        (["--env", "tests.envs_for_tests:PointEnv", "--env-kwargs", "[1]"], "JSON object"),
        (["--env", "tests.envs_for_tests:PointEnv", "--env-kwargs", '{"speed": 2}'], "failed"),
    ]
    for args, needle in cases:
        out = tmp_path / "run"
        assert main(["train", *SHORT, *args, "--out", str(out)]) == 2, args
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1, (args, err)
        assert not out.exists()
