"""Random CLI overrides and config values: `stackrl train` succeeds or exits 2 with one line."""

from __future__ import annotations

import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stackrl.algos.config import ALGOS
from stackrl.cli import main

NUMBER = st.one_of(
    st.integers(-5, 40).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["0", "-1", "1e-3", "nan", "inf", "abc", "", "1.5", "3"]),
)
FIELDS = {
    "--steps": st.integers(-3, 40).map(str),
    "--batch-size": NUMBER,
    "--buffer-size": st.sampled_from(["0", "5", "100", "-2", "x"]),
    "--actor-lr": NUMBER,
    "--critic-lr": NUMBER,
    "--gamma": NUMBER,
    "--tau": NUMBER,
    "--damping": NUMBER,
    "--block-size": NUMBER,
    "--cg-iters": NUMBER,
    "--policy-delay": NUMBER,
    "--critic-updates": st.sampled_from(["1", "2", "0", "-1"]),
    "--update-every": st.sampled_from(["1", "5", "0", "x"]),
    "--update-after": st.sampled_from(["1", "5", "0", "-4"]),
    "--eval-every": st.sampled_from(["10", "0", "7", "-1"]),
    "--seed": st.sampled_from(["0", "-1", "3", "1.5"]),
    "--actor-hidden": st.sampled_from(["4", "0", "4 4", "-1", "a"]),
    "--curvature": st.sampled_from(["none", "hessian", "gauss-newton", "fisher"]),
    "--solver": st.sampled_from(["exact", "block", "cg", "lu"]),
    "--estimator": st.sampled_from(["per-sample", "batch-mean", "mean"]),
    "--direction-dtype": st.sampled_from(["float32", "float64", "float16"]),
    "--on-divergence": st.sampled_from(["stop", "rollback", "pray"]),
    "--env": st.sampled_from(["InvertedPendulum-v5", "CartPole-v1", "Nope-v0"]),
    "--bogus-flag": st.just("1"),
}


@st.composite
def overrides(draw):
    algo = draw(st.sampled_from([*ALGOS, "nope"]))
    chosen = draw(st.lists(st.sampled_from(sorted(FIELDS)), max_size=5, unique=True))
    args = ["--algo", algo]
    for flag in chosen:
        value = draw(FIELDS[flag])
        args += [flag, *value.split(" ")] if value else [flag, value]
    return args


@pytest.mark.slow
@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(args=overrides())
def test_random_overrides_succeed_or_exit_2_with_a_message(tmp_path, capsys, args):
    out = tmp_path / "run"
    shutil.rmtree(out, ignore_errors=True)
    base = ["train", "--preset", "paper", "--no-progress", "--no-tensorboard"]
    base += ["--steps", "20", "--start-steps", "5", "--update-after", "5", "--update-every", "5"]
    base += ["--eval-every", "10", "--eval-episodes", "1", "--batch-size", "4"]
    base += ["--actor-hidden", "4", "--critic-hidden", "4", "--out", str(out)]
    code = main([*base, *args])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code in (0, 2, 3), (code, err)
    if code in (2, 3):  # one line of ours says what went wrong (others may be warnings)
        ours = [line for line in err.splitlines() if line.startswith("stackrl train:")]
        assert len(ours) == 1, (code, err)
        if code == 3:
            assert "diverged at step" in ours[0], err
    if code == 0:
        assert (out / "progress.csv").exists()
