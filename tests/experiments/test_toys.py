"""Toy examples of Sec. 6.1: directions against closed forms and autodiff, trajectories against a
plain-Python simulation, the rate analysis, and the two commands."""

from __future__ import annotations

import csv
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stackrl.cli import main
from stackrl.core.stackelberg import actor_direction
from stackrl.experiments import toys

POINTS = [(1.0, 1.0), (2.0, 2.0), (0.7, -0.4), (-0.3, 0.9), (0.05, -1.2)]
DAMPINGS = [1e-5, 1e-3, 0.1]


# --------------------------------------------------------------------------- closed forms
# Derived by hand (docs/reproduction/toys.md, "Closed forms"); no jax below this line until
# the tests.


def closed_direction(example: int, method: str, th: float, w: float, lam: float, tt: bool):
    """``D`` of each method; ``tt``: L differentiated through its target ``-θ²``. The listing
    is fsddpg's Gauss-Newton ``k1`` (one sample: batch-mean = per-sample) added, not subtracted."""
    sign = 1.0 if method == "fsddpg-listing" else -1.0
    if example == 1:  # Q = wθ², ∂J/∂θ = 2wθ, ∂J/∂w = θ², K2 = 2θ⁴
        if method == "ddpg":
            return 2 * w * th
        if method == "sddpg":
            k1 = 8 * (w + 1) * th**3 if tt else 4 * th**3 * (2 * w + 1)
        else:
            k1 = 4 * (w + 1) * th**3 if tt else 4 * w * th**3
        return 2 * w * th + sign * k1 * th**2 / (2 * th**4 + lam)
    # toy 2: Q = wθ, ∂J/∂θ = w, ∂J/∂w = θ, K2 = 2θ²
    if method == "ddpg":
        return w
    if method == "sddpg":
        k1 = 4 * w * th + 6 * th**2 if tt else 2 * w * th + 2 * (w * th + th**2)
    else:
        k1 = 2 * (w + 2 * th) * th if tt else 2 * w * th
    return w + sign * k1 * th / (2 * th**2 + lam)


def closed_critic_gradient(example: int, th: float, w: float) -> float:
    if example == 1:
        return 2 * (w * th**2 + th**2) * th**2
    return 2 * (w * th + th**2) * th


def python_simulation(example, method, steps, lr, critic_lr, lam, tt):
    th, w = toys.TOYS[example].start
    out = [(th, w)]
    for _ in range(steps):
        d = closed_direction(example, method, th, w, lam, tt)
        g = closed_critic_gradient(example, th, w)
        th, w = th + lr * d, w - critic_lr * g
        out.append((th, w))
    return np.asarray(out)


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def direction(example, method, th, w, lam, tt=False):
    return float(
        toys.toy_direction(
            toys.TOYS[example], jnp.float64(th), jnp.float64(w), method, lam, through_target=tt
        )
    )


def test_closed_forms_quoted_in_the_brief():
    """Toy 2: FSDDPG ``D = w·λ/(2θ² + λ)``; SDDPG ``D = w - (2wθ + 2(wθ+θ²))θ/(2θ² + λ)``."""
    for th, w in POINTS:
        for lam in DAMPINGS:
            fs = w * lam / (2 * th**2 + lam)
            sd = w - (2 * w * th + 2 * (w * th + th**2)) * th / (2 * th**2 + lam)
            assert direction(2, "fsddpg", th, w, lam) == pytest.approx(fs, rel=1e-9, abs=1e-12)
            assert direction(2, "sddpg", th, w, lam) == pytest.approx(sd, rel=1e-9, abs=1e-12)
            # toy 1, FSDDPG: the correction cancels ∂J/∂θ up to λ/(K2 + λ)
            fs1 = 2 * w * th * lam / (2 * th**4 + lam)
            assert direction(1, "fsddpg", th, w, lam) == pytest.approx(fs1, rel=1e-9, abs=1e-12)


def test_listing_is_ddpg_with_a_larger_actor_step():
    """The listing's D is DDPG's times ``1 + K2/(K2 + λ)``: between 1 and 2, exactly 2 at λ = 0."""
    for th, w in POINTS:
        for lam in (0.0, *DAMPINGS):
            for example, k2, ddpg in ((1, 2 * th**4, 2 * w * th), (2, 2 * th**2, w)):
                got = direction(example, "fsddpg-listing", th, w, lam)
                assert got == pytest.approx(ddpg * (1 + k2 / (k2 + lam)), rel=1e-9, abs=1e-12)
                assert abs(got) >= abs(ddpg) - 1e-12 and abs(got) <= 2 * abs(ddpg) + 1e-12


@pytest.mark.parametrize("example", toys.EXAMPLES)
@pytest.mark.parametrize("tt", [False, True])
def test_directions_equal_closed_forms(example, tt):
    for method in toys.ALL_METHODS:
        for th, w in POINTS:
            for lam in DAMPINGS:
                want = closed_direction(example, method, th, w, lam, tt)
                got = direction(example, method, th, w, lam, tt)
                assert got == pytest.approx(want, rel=1e-9, abs=1e-12), (method, th, w, lam)


@pytest.mark.parametrize("example", toys.EXAMPLES)
def test_critic_gradient_closed_form(example):
    toy = toys.TOYS[example]
    for th, w in POINTS:
        got = float(toys.critic_gradient(toy, jnp.float64(th), jnp.float64(w)))
        assert got == pytest.approx(closed_critic_gradient(example, th, w), rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("example", toys.EXAMPLES)
def test_block_solver_with_block_one_equals_exact(example):
    """One critic parameter: K2 is 1 x 1, so the ``fsddpg`` preset's block solver is exact."""
    q_fn, _ = toys._q_fns(toys.TOYS[example].power)
    obs = jnp.zeros((1, 1))
    for th, w in POINTS[:3]:
        theta, wv = jnp.array([th]), jnp.array([w])
        for method in ("sddpg", "fsddpg"):
            opts = dict(toys.METHOD_OPTIONS[method], damping=1e-3)
            exact = actor_direction(q_fn, toys._pi_fn, theta, wv, obs, -(theta**2), **opts)
            opts["solver"], opts["block_size"] = "block", 1
            block = actor_direction(q_fn, toys._pi_fn, theta, wv, obs, -(theta**2), **opts)
            np.testing.assert_allclose(block, exact, rtol=1e-12)


@pytest.mark.parametrize("example", toys.EXAMPLES)
def test_through_target_matches_autodiff_of_the_full_loss(example):
    """Through target: K1 = ∂²L/∂θ∂w, K2 = ∂²L/∂w² of the full ``L(θ, w) = (Q_w(θ) + θ²)²``
    (Hessian), or ``2 ∂r/∂θ ∂r/∂w``, ``2 (∂r/∂w)²`` of its residual ``r`` (Gauss-Newton).
    Stop-gradient: the same with ``y = -θ²`` frozen at the current θ."""
    toy = toys.TOYS[example]

    def full_loss(th, w):
        return toy.loss(th, w)

    def residual(th, w):
        return toy.q(th, w) + th**2

    for th, w in POINTS:
        th, w = jnp.float64(th), jnp.float64(w)
        dj_dth, dj_dw = jax.grad(toy.q, argnums=(0, 1))(th, w)
        k2 = jax.grad(jax.grad(full_loss, argnums=1), argnums=1)(th, w)
        k1 = jax.grad(jax.grad(full_loss, argnums=1), argnums=0)(th, w)
        dr_dth, dr_dw = jax.grad(residual, argnums=(0, 1))(th, w)
        y = -(th**2)
        k1_frozen = jax.grad(jax.grad(lambda a, b, y=y: (toy.q(a, b) - y) ** 2, 1), 0)(th, w)
        for lam in DAMPINGS:
            want_s = dj_dth - k1 * dj_dw / (k2 + lam)
            want_f = dj_dth - 2 * dr_dth * dr_dw * dj_dw / (2 * dr_dw**2 + lam)
            want_sg = dj_dth - k1_frozen * dj_dw / (k2 + lam)
            assert direction(example, "sddpg", th, w, lam, True) == pytest.approx(
                float(want_s), rel=1e-9, abs=1e-12
            )
            assert direction(example, "fsddpg", th, w, lam, True) == pytest.approx(
                float(want_f), rel=1e-9, abs=1e-12
            )
            assert direction(example, "sddpg", th, w, lam, False) == pytest.approx(
                float(want_sg), rel=1e-9, abs=1e-12
            )


@pytest.mark.parametrize("example", toys.EXAMPLES)
def test_short_trajectory_matches_plain_python(example):
    """20 steps of the jitted scan equal the update rule written with the closed forms."""
    for tt in (False, True):
        for method in toys.ALL_METHODS:
            for lam in (1e-5, 0.1):
                got = toys.simulate(toys.TOYS[example], method, 20, 0.1, 0.05, lam, tt)
                want = python_simulation(example, method, 20, 0.1, 0.05, lam, tt)
                assert got.shape == (21, 2)
                # the listing through the target blows up on toy 1: compare while it is finite
                n = int(np.argmax(~(np.abs(want) < 1e6).all(axis=1))) or len(want)
                assert n >= 5, (method, tt, lam)
                np.testing.assert_allclose(got[:n], want[:n], rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- rates, metrics


def test_rate_analysis_at_the_optima():
    """Toy 1: the critic row of J_S vanishes at θ = 0 (K2 = 2θ⁴ = 0): v = 0, rate 1 for every
    method. Toy 2, DDPG: M = [[1, A], [0, 1]], S = [[0, -1/2], [-1/2, 0]], v = 1/4, ψ = 1."""
    a, b = 0.1, 0.05
    for method in toys.METHODS:
        for tt in (False, True):
            r = toys.rate_analysis(toys.TOYS[1], method, a, b, 1e-5, tt)
            np.testing.assert_allclose(r["M"], [[1 - 2 * a, 0.0], [0.0, 1.0]], atol=1e-12)
            assert r["v"] == pytest.approx(0.0, abs=1e-20)
            assert r["rate"] == pytest.approx(1.0)
            assert r["spectral_radius"] == pytest.approx(1.0)
            assert not r["theorem_applies"]
    r = toys.rate_analysis(toys.TOYS[2], "ddpg", a, b, 1e-5)
    np.testing.assert_allclose(r["M"], [[1.0, a], [0.0, 1.0]], atol=1e-12)
    assert (r["v"], r["psi"], r["rate"]) == pytest.approx((0.25, 1.0, 0.875))
    # λ → 0 along the toy-1 best response: SDDPG (stop-gradient) D = -2θ(w+1)
    r = toys.rate_analysis(toys.TOYS[1], "sddpg", a, b, 0.0, False, point=(1e-2, -1.0))
    np.testing.assert_allclose(r["J_S"][0], [0.0, 2e-2], atol=1e-9)
    # λ = 0 exactly at θ = 0 is a 0/0: reported as NaN, not raised
    r = toys.rate_analysis(toys.TOYS[1], "sddpg", a, b, 0.0, False)
    assert math.isnan(r["rate"])


def test_paper_appendix_d_numbers():
    paper = toys.paper_appendix_d_example()
    assert paper["sddpg"]["rate"] == pytest.approx(1.0)
    assert paper["fsddpg"]["rate"] == pytest.approx(0.5)
    assert not paper["fsddpg"]["S_positive_definite"]


def test_limit_cycle_detector():
    toy = toys.TOYS[2]
    t = np.arange(4001)
    circle = np.stack([np.cos(0.05 * t), np.sin(0.05 * t)], axis=1)
    assert toys.is_limit_cycle(toys.trajectory_metrics(toy, circle))
    spiral = circle / np.sqrt(1.0 + t)[:, None]
    assert not toys.is_limit_cycle(toys.trajectory_metrics(toy, spiral))
    blown = circle.copy()
    blown[-1] = np.inf
    m = toys.trajectory_metrics(toy, blown)
    assert m["diverged"] and not toys.is_limit_cycle(m)


# --------------------------------------------------------------------------- commands


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_cli_toy_single_method(tmp_path):
    out = tmp_path / "toy2"
    args = ["--example", "2", "--method", "fsddpg", "--steps", "7", "--damping", "0.1"]
    assert main(["toy", *args, "--out", str(out)]) == 0
    rows = read_rows(out / "trajectory.csv")
    assert list(rows[0]) == ["t", "theta", "w", "distance", "L", "J"]
    assert len(rows) == 8
    assert (float(rows[0]["theta"]), float(rows[0]["w"])) == (2.0, 2.0)
    want = python_simulation(2, "fsddpg", 7, 0.1, 0.1, 0.1, False)
    np.testing.assert_allclose([float(r["w"]) for r in rows], want[:, 1], rtol=1e-10)
    np.testing.assert_allclose([float(r["theta"]) for r in rows], want[:, 0], rtol=1e-10)
    for name in ("trajectory_L", "trajectory_J", "trajectory_J_best_response", "distance"):
        assert (out / f"{name}.png").stat().st_size > 0


def test_cli_toy_all_methods(tmp_path):
    out = tmp_path / "toy1"
    assert (
        main(["toy", "--example", "1", "--steps", "5", "--through-target", "--out", str(out)]) == 0
    )
    rows = read_rows(out / "trajectory.csv")
    assert list(rows[0]) == ["method", "t", "theta", "w", "distance", "L", "J"]
    assert len(rows) == 3 * 6
    assert {r["method"] for r in rows} == set(toys.METHODS)
    for method in toys.METHODS:
        per = read_rows(out / f"trajectory_{method}.csv")
        assert len(per) == 6 and list(per[0])[0] == "t"
        # --through-target took effect: the closed forms of App. D's algebra, step by step.
        want = python_simulation(1, method, 5, 0.1, 0.1, 1e-5, True)
        got = [(float(r["theta"]), float(r["w"])) for r in per]
        np.testing.assert_allclose(got, want, rtol=1e-10, err_msg=method)
    stopped = python_simulation(1, "sddpg", 5, 0.1, 0.1, 1e-5, False)
    assert not np.allclose(stopped, python_simulation(1, "sddpg", 5, 0.1, 0.1, 1e-5, True))
    assert (out / "distance.png").exists()


def test_cli_toy_method_list_with_the_listing(tmp_path, capsys):
    out = tmp_path / "toy2"
    args = ["--example", "2", "--method", "ddpg,fsddpg-listing", "--steps", "6", "--out", str(out)]
    assert main(["toy", *args]) == 0
    assert "fsddpg-listing final theta" in capsys.readouterr().out
    rows = read_rows(out / "trajectory.csv")
    assert [r["method"] for r in rows] == ["ddpg"] * 7 + ["fsddpg-listing"] * 7
    for method in ("ddpg", "fsddpg-listing"):
        per = read_rows(out / f"trajectory_{method}.csv")
        want = python_simulation(2, method, 6, 0.1, 0.1, 1e-5, False)
        got = [(float(r["theta"]), float(r["w"])) for r in per]
        np.testing.assert_allclose(got, want, rtol=1e-10, err_msg=method)
    config = json.loads((out / "config.json").read_text())
    assert config["methods"] == ["ddpg", "fsddpg-listing"]
    assert config["versions"]["jax"] == jax.__version__  # provenance, as a training run's


def test_cli_toy_rate(tmp_path, capsys, monkeypatch):
    # The command's wiring and files, for two of the three methods; every method's analysis is
    # test_rate_analysis_at_the_optima's (the third method was about 40% of this test's time).
    # The rate table and the plot read the name each module bound at import.
    from stackrl.experiments.toys import plots, rates

    for module in (rates, plots):
        monkeypatch.setattr(module, "METHODS", ("ddpg", "fsddpg"))
    assert main(["toy-rate", "--example", "2", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "1-v/2psi" in text and "fsddpg" in text
    assert (tmp_path / "rates.csv").exists() and (tmp_path / "local_rate.png").exists()
    with open(tmp_path / "rates.csv") as f:
        assert {row["method"] for row in csv.DictReader(f)} == {"ddpg", "fsddpg"}


@pytest.mark.parametrize(
    "args, needle",
    [
        (["toy", "--example", "3"], "--example='3'"),
        (["toy", "--method", "td3"], "--method='td3'"),
        (["toy", "--method", "ddpg,td3"], "--method='ddpg,td3'"),
        (["toy", "--method", "ddpg,ddpg"], "--method='ddpg,ddpg'"),
        (["toy", "--steps", "0"], "--steps='0'"),
        (["toy", "--steps", "many"], "--steps='many'"),
        (["toy", "--lr", "0"], "--lr='0'"),
        (["toy", "--critic-lr", "-0.1"], "--critic-lr='-0.1'"),
        (["toy", "--damping", "-1"], "--damping='-1'"),
        (["toy", "--damping", "nan"], "--damping='nan'"),
        (["toy-rate", "--example", "0"], "--example='0'"),
        (["toy-rate", "--lr", "-1"], "--lr='-1'"),
    ],
)
def test_bad_input_exits_2(tmp_path, capsys, args, needle):
    code = main([*args, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert needle in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_cli_toy_sweep_writes_its_tables_and_the_old_spelling_still_runs(tmp_path, capsys):
    import subprocess
    import sys

    from stackrl.cli import main

    out = tmp_path / "grid"
    args = ["--steps", "20", "--examples", "1", "--dampings", "0.1", "--quiet", "--out", str(out)]
    assert main(["toy-sweep", *args]) == 0
    for name in ("sweep_runs.csv", "sweep_claims.csv", "sweep_summary.md"):
        assert (out / name).stat().st_size > 0, name
    runs = (out / "sweep_runs.csv").read_text().splitlines()
    # The 4 x 5 (A, B) grid; per cell DDPG once (no L in its direction), SDDPG and FSDDPG with
    # the target stopped and through it.
    assert len(runs) == 1 + 4 * 5 * (1 + 2 + 2)
    assert "wrote sweep_runs.csv" in capsys.readouterr().out
    old = [sys.executable, "-m", "stackrl.experiments.toys"]
    done = subprocess.run([*old, "sweep", "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "stackrl toy-sweep" in done.stdout
    done = subprocess.run(old, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "usage" in done.stderr
