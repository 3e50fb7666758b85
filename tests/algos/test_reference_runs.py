"""Every family's presets replay their reference runs (tests/data/reference): the same rows and
the same final parameters as the code that wrote them.

The deterministic family's references were first written before the algorithm interface existed
(tests/data/make_reference.py), and the move onto the interface changed no number. Each
reference records the machine's fingerprint: on a machine that rounds alike the replay is
bit for bit; on another, training amplifies rounding, and the test compares what survives it.
"""

from __future__ import annotations

import importlib.util
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
spec = importlib.util.spec_from_file_location("make_reference", DATA / "make_reference.py")
make_reference = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_reference)


def close(a: str, b: str, rtol: float, atol: float = 0.0) -> bool:
    x, y = float(a), float(b)
    if np.isnan(x) or np.isnan(y):
        return np.isnan(x) and np.isnan(y)
    return abs(x - y) <= max(rtol * max(1.0, abs(y)), atol)


# On a machine that rounds otherwise, the replays drift from the references as training
# amplifies the last bit (measured, one AMD EPYC against the references' machine: 1e-8 to
# 2.1e-4 in every row to step 300, the first evaluation included, up to 1e-2 by step 600 for
# DDPG-TTSU): there the rows to step 300 are compared at 1e-3 (counts within one unit: an
# episode's length, a saturated action), the CHAOTIC presets' only by their shape, and no
# parameters; the test says so in a warning.
FOREIGN_STEPS, FOREIGN_RTOL = 300, 1e-3
FOREIGN_ATOL = {
    "eval_return_mean": 1.0,
    "eval_return_std": 1.0,
    "train_episode_return": 1.0,
    "action_saturation": 0.02,
}


@pytest.fixture(scope="module")
def machine():
    return make_reference.machine_fingerprint()


@pytest.mark.parametrize("algo", make_reference.PRESETS)
def test_a_preset_replays_its_reference_run(algo, tmp_path, machine):
    ref = json.loads((DATA / "reference" / f"{algo}.json").read_text())
    assert ref["settings"] == make_reference.SETTINGS
    home = ref.get("machine") == machine  # the machine the references were written on, or alike
    cpu = ref.get("cpu", "unrecorded")
    where = "" if home else f" (another machine than the references': {cpu})"
    agent = make_reference.run(algo, tmp_path / algo)
    for name in ("progress", "diagnostics"):
        got = make_reference.rows(tmp_path / algo / f"{name}.csv")
        want = ref[name]
        assert [r["step"] for r in got] == [r["step"] for r in want], name
        for g, w in zip(got, want, strict=True):
            assert set(g) == set(w), name
            if home:  # the same numbers (equal on one machine; 1e-4 for the CSV's rounding)
                bad = {k: (g[k], w[k]) for k in w if not close(g[k], w[k], 1e-4)}
            elif algo in make_reference.CHAOTIC or int(w["step"]) > FOREIGN_STEPS:
                bad = {k: (g[k], w[k]) for k in w if np.isnan(float(g[k])) != np.isnan(float(w[k]))}
            else:
                bad = {
                    k: (g[k], w[k])
                    for k in w
                    if not close(g[k], w[k], FOREIGN_RTOL, FOREIGN_ATOL.get(k, 0.0))
                }
            assert not bad, f"{name} at step {w['step']}{where}: {bad} (got, reference)"
    if not home:
        warnings.warn(
            f"{algo}: the reference runs were written on another machine ({cpu}) or "
            f"with other versions; compared to step {FOREIGN_STEPS} only, and no parameters",
            stacklevel=1,
        )
        return
    params = make_reference.params(agent)
    with np.load(DATA / "reference" / f"{algo}.npz") as saved:
        assert sorted(saved.files) == sorted(params)
        for key in saved.files:
            np.testing.assert_allclose(params[key], saved[key], rtol=1e-4, atol=1e-5, err_msg=key)
