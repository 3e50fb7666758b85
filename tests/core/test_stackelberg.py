"""Properties 1-5 of the Stackelberg direction (docs/method.md §3), against a dense reference."""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from stackrl.core import stackelberg
from tests.core.problems import (
    by_batch,
    equations,
    make_problem,
    mode_id,
    n_params,
    pi_fn,
    q_fn,
    q_fn_relu,
    q_hessian_relu,
    q_taps,
    q_taps_relu,
)
from tests.core.reference import listing_transcription, reference_direction


def actor_direction(q, pi, theta, w, obs, y, **options):
    """The function under test, jitted (one compile instead of op-by-op dispatch)."""
    return _jitted(q, pi, tuple(sorted(options.items())))(theta, w, obs, y)


def actor_direction_and_info(q, pi, theta, w, obs, y, **options):
    return jax.jit(lambda *a: stackelberg.actor_direction_and_info(q, pi, *a, **options))(
        theta, w, obs, y
    )


_cache = {}


def _jitted(q, pi, options):
    key = (q, pi, options)
    if key not in _cache:
        _cache[key] = jax.jit(lambda *a: stackelberg.actor_direction(q, pi, *a, **dict(options)))
    return _cache[key]


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def flat(tree):
    return np.asarray(ravel_pytree(tree)[0])


def rel_err(a, b):
    a, b = flat(a), flat(b)
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


MODES = [
    dict(curvature="none"),
    *[
        dict(curvature=c, solver=s, estimator=e)
        for c, s, e in itertools.product(
            ["hessian", "gauss-newton"], ["exact", "block", "cg"], ["per-sample", "batch-mean"]
        )
        if not (c == "hessian" and e == "batch-mean")
    ],
]
GN_EXACT = dict(curvature="gauss-newton", solver="exact", estimator="per-sample")


@pytest.mark.parametrize("mode, batch", by_batch(MODES, [GN_EXACT]))
def test_property1_matches_dense_reference(mode, batch):
    # The seeds in one test, not parametrized: the second and third reuse the first's compiled
    # programs, which pytest-xdist could otherwise send to another worker to compile again.
    for seed in [0, 1, 2]:
        theta, w, obs, y = make_problem(seed, batch=batch)
        assert (batch < n_params(w)) == (batch == 8)
        for block_size, sign, damping in [(1, -1.0, 1e-5), (3, 1.0, 1e-2)]:
            kw = dict(mode, block_size=block_size, cg_iters=4, damping=damping, sign=sign)
            got = actor_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
            want = reference_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
            assert rel_err(got, want) < 1e-6, (seed, kw)


@pytest.mark.parametrize(
    "curvature, batch",
    [("hessian", 8), ("gauss-newton", 8), ("gauss-newton", 40)],
    ids=["8-hessian", "8-gauss-newton", "40-gauss-newton"],
)
def test_property2_block_of_whole_array_and_long_cg_equal_exact(curvature, batch):
    # A critic whose parameters are one flat array: then a block of size >= |w| is all of K2.
    theta, w_tree, obs, y = make_problem(3, batch=batch)
    w_flat, unravel = ravel_pytree(w_tree)

    def q_flat(wf, o, a):
        return q_fn(unravel(wf), o, a)

    common = dict(curvature=curvature, damping=1e-2)
    exact = actor_direction(q_flat, pi_fn, theta, w_flat, obs, y, solver="exact", **common)
    block = actor_direction(
        q_flat, pi_fn, theta, w_flat, obs, y, solver="block", block_size=w_flat.size, **common
    )
    assert rel_err(block, exact) < 1e-9
    cg = actor_direction(
        q_flat, pi_fn, theta, w_flat, obs, y, solver="cg", cg_iters=4 * w_flat.size, **common
    )
    assert rel_err(cg, exact) < 1e-6
    # With several arrays, blocks never cross an array boundary (docs/method.md §2, choice 2):
    # a block size >= every array is the per-array block diagonal, not the exact solve.
    big = max(x.size for x in jax.tree_util.tree_leaves(w_tree))
    per_array = actor_direction(
        q_fn, pi_fn, theta, w_tree, obs, y, solver="block", block_size=big, **common
    )
    want = reference_direction(
        q_fn, pi_fn, theta, w_tree, obs, y, solver="block", block_size=big, **common
    )
    assert rel_err(per_array, want) < 1e-9


def test_property3_gauss_newton_exact_vanishes_when_w_overparameterizes_batch():
    for seed in [0, 1, 2]:  # one test: the seeds reuse the compiled programs
        theta, w, obs, y = make_problem(seed, batch=8)
        assert n_params(w) >= 8
        dpg = flat(actor_direction(q_fn, pi_fn, theta, w, obs, y, curvature="none"))
        norms = []
        for damping in [1e-2, 1e-5, 1e-8, 1e-11]:
            d = flat(
                actor_direction(
                    q_fn,
                    pi_fn,
                    theta,
                    w,
                    obs,
                    y,
                    curvature="gauss-newton",
                    solver="exact",
                    damping=damping,
                )
            )
            norms.append(np.linalg.norm(d) / np.linalg.norm(dpg))
        assert norms[-1] < 1e-6, seed
        assert all(a > b for a, b in zip(norms, norms[1:], strict=False)), (seed, norms)


def _mean_q(theta, w, obs):
    return jnp.mean(q_fn(w, obs, pi_fn(theta, obs)))


def test_property4_listing_is_rescaled_dpg_and_matches_transcription():
    batch = 8  # the batch-mean estimator has one row at any B
    listing = dict(
        curvature="gauss-newton",
        estimator="batch-mean",
        solver="block",
        block_size=1,
        damping=1e-5,
        sign=1.0,
    )
    for seed in [0, 1, 2]:  # one test: the seeds reuse the compiled programs
        theta, w, obs, y = make_problem(seed, batch=batch)
        d = actor_direction(q_fn, pi_fn, theta, w, obs, y, **listing)
        dpg = flat(actor_direction(q_fn, pi_fn, theta, w, obs, y, curvature="none"))
        _, m = jax.grad(_mean_q, argnums=(0, 1))(theta, w, obs)
        m = flat(m)
        factor = 1.0 + np.sum(2 * m**2 / (2 * m**2 + 1e-5))
        np.testing.assert_allclose(
            flat(d), dpg * factor, rtol=1e-9, atol=1e-14, err_msg=f"seed {seed}"
        )
        assert rel_err(d, listing_transcription(q_fn, pi_fn, theta, w, obs)) < 1e-9, seed


@pytest.mark.parametrize("solver", ["exact", "block", "cg"])
@pytest.mark.parametrize("batch", [8, 40])
def test_property5_zero_residual_hessian_equals_gauss_newton(solver, batch):
    theta, w, obs, _ = make_problem(4, batch=batch)
    y = q_fn(w, obs, pi_fn(theta, obs))  # residuals exactly zero
    kw = dict(solver=solver, block_size=2, cg_iters=5, damping=1e-3)
    hess = actor_direction(q_fn, pi_fn, theta, w, obs, y, curvature="hessian", **kw)
    gn = actor_direction(q_fn, pi_fn, theta, w, obs, y, curvature="gauss-newton", **kw)
    assert rel_err(hess, gn) < 1e-6
    # ... and with noisy targets they differ, so the test above can fail.
    _, _, _, y_noisy = make_problem(4, batch=batch)
    hess2 = actor_direction(q_fn, pi_fn, theta, w, obs, y_noisy, curvature="hessian", **kw)
    gn2 = actor_direction(q_fn, pi_fn, theta, w, obs, y_noisy, curvature="gauss-newton", **kw)
    assert rel_err(hess2, gn2) > 1e-3


PAPER_MODES = [
    # The paper-follower presets' modes and the exact Gauss-Newton solve. The one branch on
    # sizes (B against |w|) takes the same side here (B = 100, |w| = 673) as at B = 8, so the
    # small problems above check the other modes (blocks of 4, say).
    dict(curvature="gauss-newton", solver="block", block_size=1),
    dict(curvature="gauss-newton", solver="exact"),
    dict(curvature="gauss-newton", solver="cg", cg_iters=5),
    dict(curvature="gauss-newton", estimator="batch-mean", solver="block", sign=1.0),
    dict(curvature="hessian", solver="exact"),
    dict(curvature="hessian", solver="block", block_size=1),
    dict(curvature="hessian", solver="cg", cg_iters=5),
]


@pytest.mark.parametrize("mode", PAPER_MODES, ids=mode_id)
def test_paper_sized_case_matches_dense_reference(mode):
    # 17-dim observations, 6-dim actions, 16x16 networks, B = 100 (HalfCheetah, paper preset).
    theta, w, obs, y = make_problem(5, obs_dim=17, act_dim=6, hidden=(16, 16), batch=100)
    kw = dict(mode, damping=mode.get("damping", 1e-3))
    got = actor_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
    want = reference_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
    assert rel_err(got, want) < 1e-6


@pytest.mark.parametrize("mode", MODES[1:], ids=mode_id)
def test_jit_and_vmap_over_seeds_equal_jitted_and_plain_calls(mode):
    # vmap over two problems against the jitted calls, in every mode. The jitted function is
    # what every other test here checks against the dense reference; an eager call compiles
    # each primitive on its first use (15 s for the exact Hessian here), so the jitted call
    # equals the eager one is checked in one mode, on a path the others share.
    problems = [make_problem(s, batch=8) for s in range(2)]
    kw = dict(mode, block_size=2, cg_iters=3, damping=1e-3)

    def direction(theta, w, obs, y):
        return stackelberg.actor_direction(q_fn, pi_fn, theta, w, obs, y, **kw)

    jitted = jax.jit(direction)
    singles = [jitted(*p) for p in problems]
    assert rel_err(singles[0], singles[1]) > 1e-3  # two different problems
    if mode == dict(curvature="gauss-newton", solver="block", estimator="per-sample"):
        assert rel_err(singles[0], direction(*problems[0])) < 1e-9
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *problems)
    batched = jax.jit(jax.vmap(direction))(*stacked)
    for i, want in enumerate(singles):
        assert rel_err(jax.tree_util.tree_map(lambda x, i=i: x[i], batched), want) < 1e-9


@pytest.mark.parametrize("mode", MODES[1:], ids=mode_id)
def test_float32_close_to_float64(mode):
    kw = dict(mode, block_size=2, cg_iters=3, damping=1e-2)
    p64 = make_problem(6, batch=8)
    p32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), p64)
    d32 = actor_direction(q_fn, pi_fn, *p32, **kw)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(d32))
    # Loose on purpose: a damped solve amplifies float32 rounding by its condition number.
    assert rel_err(d32, actor_direction(q_fn, pi_fn, *p64, **kw)) < 1e-2


def test_cg_residual_reported_and_shrinks():
    theta, w, obs, y = make_problem(7, batch=40)
    res = []
    for iters in [1, 5, 40]:
        _, info = actor_direction_and_info(
            q_fn, pi_fn, theta, w, obs, y, solver="cg", cg_iters=iters, damping=1e-2
        )
        res.append(float(info.cg_residual))
    assert res[0] > res[1] > res[2]
    _, info = actor_direction_and_info(q_fn, pi_fn, theta, w, obs, y, solver="block")
    assert np.isnan(float(info.cg_residual))


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(curvature="fisher"), "curvature"),
        (dict(solver="lu"), "solver"),
        (dict(estimator="mean"), "estimator"),
        (dict(curvature="hessian", estimator="batch-mean"), "batch-mean"),
        (dict(block_size=0), "block_size"),
        (dict(cg_iters=0), "cg_iters"),
        (dict(damping=-1.0), "damping"),
        (dict(damping=float("nan")), "damping"),
        (dict(sign=float("inf")), "sign"),
    ],
)
def test_invalid_options_raise_value_error_naming_field(bad, message):
    theta, w, obs, y = make_problem(0)
    with pytest.raises(ValueError, match=message):
        stackelberg.actor_direction(q_fn, pi_fn, theta, w, obs, y, **bad)


FACTORED = [
    dict(solver=solver, block_size=o)
    for solver, o in [("exact", 1), ("block", 1), ("block", 2), ("block", 3), ("cg", 1)]
]
# The blocks at B = 8, the exact solve at both sides of |w|, CG at B = 40.
FACTORED_CASES = by_batch(FACTORED[:4], [FACTORED[0], FACTORED[4]])


@pytest.mark.parametrize("mode, batch", FACTORED_CASES)
def test_factored_gauss_newton_matches_dense_reference(mode, batch):
    # The per-layer path (q_taps): exact through B x B or |w| x |w|, blocks inside a row of a
    # kernel (2 divides the 4 hidden units) and across rows (3 does not), CG.
    theta, w, obs, y = make_problem(6, batch=batch)
    kw = dict(mode, curvature="gauss-newton", cg_iters=4, damping=1e-3, sign=-1.0)
    got, info = actor_direction_and_info(q_fn, pi_fn, theta, w, obs, y, q_taps=q_taps, **kw)
    want = reference_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
    assert rel_err(got, want) < 1e-9
    dpg = actor_direction(q_fn, pi_fn, theta, w, obs, y, curvature="none")
    assert rel_err(info.grad_theta_j, dpg) < 1e-12
    generic, generic_info = actor_direction_and_info(q_fn, pi_fn, theta, w, obs, y, **kw)
    assert rel_err(got, generic) < 1e-9
    if mode["solver"] == "cg":
        assert abs(float(info.cg_residual) - float(generic_info.cg_residual)) < 1e-9


def test_factored_gauss_newton_rejects_taps_of_the_wrong_shape():
    theta, w, obs, y = make_problem(0)

    def bad_taps(w_, o, a):
        taps = q_taps(w_, o, a)
        return taps._replace(factors=taps.factors[:1])

    with pytest.raises(ValueError, match="one LeafFactor per parameter array"):
        stackelberg.actor_direction(q_fn, pi_fn, theta, w, obs, y, q_taps=bad_taps)


# Blocks on the diagonal (1), inside a row of a kernel (2 divides the 4 hidden units), across
# rows (3 does not), and one block per array (64 exceeds every array's size); per-sample rows
# vmapped or factored (taps); B < |w| and B > |w|; both signs, each with or without taps.
@pytest.mark.parametrize(
    "with_taps, batch, block_size, hidden, sign, damping",
    [
        (False, 8, 1, (4,), -1.0, 1e-5),
        (False, 40, 3, (4, 4), 1.0, 1e-2),
        (True, 8, 2, (4, 4), -1.0, 1e-5),
        (True, 8, 3, (4,), 1.0, 1e-2),
        (True, 40, 1, (4, 4), 1.0, 1e-2),
        (True, 40, 64, (4,), -1.0, 1e-5),
    ],
)
def test_piecewise_linear_critic_hessian_blocks_match_dense_reference(
    with_taps, batch, block_size, hidden, sign, damping
):
    # A ReLU critic: the blocks of the exact Hessian inside each array are Gauss-Newton
    # blocks, so SDDPG-BD needs no |w| x |w| Hessian (stackelberg's module docstring). Two
    # hidden layers: a first layer's arrays reach Q through two ReLU layers.
    theta, w, obs, y = make_problem(8, batch=batch, hidden=hidden)
    taps = q_taps_relu if with_taps else None
    kw = dict(
        curvature="hessian", solver="block", block_size=block_size, damping=damping, sign=sign
    )
    want = reference_direction(q_fn_relu, pi_fn, theta, w, obs, y, **kw)
    got = actor_direction(
        q_fn_relu, pi_fn, theta, w, obs, y, piecewise_linear_critic=True, q_taps=taps, **kw
    )
    assert rel_err(got, want) < 1e-9
    dense = actor_direction(q_fn_relu, pi_fn, theta, w, obs, y, q_taps=taps, **kw)
    assert rel_err(got, dense) < 1e-9
    dpg = actor_direction(q_fn_relu, pi_fn, theta, w, obs, y, curvature="none")
    assert rel_err(got, dpg) > 1e-3  # the correction is not negligible here


def test_piecewise_linear_critic_is_wrong_for_a_smooth_critic():
    # With tanh units the Hessian's blocks carry residual terms that Gauss-Newton drops: the
    # declaration changes the direction, so it must be the caller's, not a default.
    theta, w, obs, y = make_problem(8, batch=40)
    kw = dict(curvature="hessian", solver="block", block_size=1, damping=1e-5)
    want = reference_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
    assert rel_err(actor_direction(q_fn, pi_fn, theta, w, obs, y, **kw), want) < 1e-9
    wrong = actor_direction(q_fn, pi_fn, theta, w, obs, y, piecewise_linear_critic=True, **kw)
    assert rel_err(wrong, want) > 1e-3


def test_learner_critic_hessian_blocks_without_the_hessian_at_paper_size():
    # The learner's own networks (Flax ReLU critic, its taps) at HalfCheetah's sizes and the
    # paper preset's batch: the factored blocks equal those of the formed Hessian.
    from stackrl.core.networks import Actor, Critic, critic_taps

    rng = np.random.default_rng(3)
    obs = jnp.asarray(rng.normal(size=(100, 17)))
    act = jnp.asarray(rng.uniform(-1, 1, size=(100, 6)))
    actor, critic = Actor((16, 16), 6, (0.0,) * 6, (1.0,) * 6), Critic((16, 16))
    theta = jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float64), actor.init(jax.random.PRNGKey(0), obs)
    )
    w = jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float64), critic.init(jax.random.PRNGKey(1), obs, act)
    )
    y = jnp.asarray(rng.normal(size=100))
    kw = dict(curvature="hessian", solver="block", block_size=1, damping=1e-5)
    want = actor_direction(critic.apply, actor.apply, theta, w, obs, y, **kw)
    got = actor_direction(
        critic.apply,
        actor.apply,
        theta,
        w,
        obs,
        y,
        q_taps=critic_taps,
        piecewise_linear_critic=True,
        **kw,
    )
    assert rel_err(got, want) < 1e-8


def _relu_loss(w, obs, act, y):
    return jnp.mean((q_fn_relu(w, obs, act) - y) ** 2)


# One to three hidden layers (the chain P = diag W diag ... between layers two apart), B < |w|
# and B > |w|.
@pytest.mark.parametrize("hidden, batch", [((4,), 5), ((4, 4), 8), ((3, 4, 5), 6), ((4,), 60)])
def test_relu_mlp_loss_hessian_equals_jax_hessian(hidden, batch):
    theta, w, obs, y = make_problem(9, hidden=hidden, batch=batch)
    act = pi_fn(theta, obs)
    w_flat, unravel = ravel_pytree(w)
    want = jax.jit(jax.hessian(lambda v: _relu_loss(unravel(v), obs, act, y)))(w_flat)
    got = jax.jit(q_hessian_relu)(w, obs, act, y)
    assert np.max(np.abs(got - want)) < 1e-12 * np.max(np.abs(want))
    # The residual terms are there and matter: Gauss-Newton alone is another matrix.
    rows = jax.jit(
        jax.vmap(
            jax.grad(lambda v, o, a: q_fn_relu(unravel(v), o[None], a[None])[0]),
            in_axes=(None, 0, 0),
        )
    )(w_flat, obs, act)
    gauss_newton = (2.0 / batch) * rows.T @ rows
    assert np.max(np.abs(got - gauss_newton)) > 1e-3 * np.max(np.abs(want))


@pytest.mark.parametrize("solver, block_size", [("exact", 1), ("block", 2)])
def test_loss_hessian_gives_the_dense_reference_direction(solver, block_size):
    theta, w, obs, y = make_problem(10, hidden=(4, 4), batch=12)
    for sign, damping in [(-1.0, 1e-5), (1.0, 1e-2)]:
        kw = dict(
            curvature="hessian", solver=solver, block_size=block_size, damping=damping, sign=sign
        )
        want = reference_direction(q_fn_relu, pi_fn, theta, w, obs, y, **kw)
        got = actor_direction(q_fn_relu, pi_fn, theta, w, obs, y, loss_hessian=q_hessian_relu, **kw)
        # Looser than elsewhere: with damping 1e-5 the solve's condition number amplifies the
        # two Hessians' rounding differences (~1e-16) even in float64.
        assert rel_err(got, want) < 1e-6
    # The matrix given is the one used (jax.hessian would give the reference again).
    doubled = actor_direction(
        q_fn_relu, pi_fn, theta, w, obs, y, loss_hessian=_doubled_hessian, **kw
    )
    assert rel_err(doubled, want) > 1e-3


def _doubled_hessian(w, obs, act, y):
    return 2.0 * q_hessian_relu(w, obs, act, y)


# Paper size at HalfCheetah's dimensions; a deep net whose layer names Dense_10 < Dense_2 sort
# out of layer order in the flat vector.
@pytest.mark.parametrize("hidden, obs_dim, act_dim", [((16, 16), 17, 6), ((2,) * 10, 3, 2)])
def test_critic_loss_hessian_equals_jax_hessian_in_w_order(hidden, obs_dim, act_dim):
    from stackrl.core.networks import Critic, critic_loss_hessian

    rng = np.random.default_rng(4)
    obs = jnp.asarray(rng.normal(size=(100, obs_dim)))
    act = jnp.asarray(rng.uniform(-1, 1, size=(100, act_dim)))
    critic = Critic(hidden)
    w = critic.init(jax.random.PRNGKey(1), obs, act)
    # Random biases as well (Flax starts them at 0), so no layer of the narrow deep net is dead.
    w = jax.tree_util.tree_map(lambda x: jnp.asarray(x + rng.normal(size=x.shape), jnp.float64), w)
    y = jnp.asarray(rng.normal(size=100))
    w_flat, unravel = ravel_pytree(w)

    def q_single(v, o, a):
        return critic.apply(unravel(v), o[None], a[None])[0]

    loss = jax.jit(jax.hessian(lambda v: jnp.mean((critic.apply(unravel(v), obs, act) - y) ** 2)))
    want = loss(w_flat)
    got = jax.jit(critic_loss_hessian)(w, obs, act, y)
    assert np.max(np.abs(got - want)) < 1e-10 * np.max(np.abs(want))
    rows = jax.jit(jax.vmap(jax.grad(q_single), in_axes=(None, 0, 0)))(w_flat, obs, act)
    gauss_newton = (2.0 / 100) * rows.T @ rows  # the residual terms are there
    assert np.max(np.abs(got - gauss_newton)) > 1e-3 * np.max(np.abs(want))
    with pytest.raises(ValueError, match="parameters of a Critic"):
        critic_loss_hessian({"params": {"net": w["params"]["net"], "x": 1.0}}, obs, act, y)


def _shapes(jaxpr) -> set[tuple[int, ...]]:
    """Every value's shape in ``jaxpr`` and the jaxprs nested in its equations."""
    return {tuple(v.aval.shape) for eqn in equations(jaxpr) for v in eqn.outvars}


@pytest.mark.parametrize("algo, forms_hessian", [("sddpg-bd", False), ("sddpg", True)])
def test_the_learner_forms_the_hessian_only_for_exact_sddpg(algo, forms_hessian):
    # Traced, not run: the learner's actor step at HalfCheetah's sizes holds a |w| x |w| value
    # for full SDDPG (the check can fail) and none for SDDPG-BD (the shortcut is taken).
    from stackrl.algos.base import Batch
    from stackrl.algos.config import resolve
    from stackrl.algos.deterministic import Learner

    with jax.enable_x64(False):
        learner = Learner(resolve(algo, "paper"), 17, -np.ones(6), np.ones(6))
        state = learner.init(jax.random.PRNGKey(0))
        n_w = n_params(state.critic) // learner.n_critics
        z = functools.partial(jnp.zeros, dtype=jnp.float32)
        batch = Batch(z((100, 17)), z((100, 6)), z(100), z((100, 17)), z(100), z((100, 0)))
        jaxpr = jax.make_jaxpr(learner._actor_step)(
            state, batch, jnp.zeros(100, jnp.float32), state.critic
        )
    assert ((n_w, n_w) in _shapes(jaxpr.jaxpr)) == forms_hessian


def test_only_the_exact_hessian_solver_is_refused_for_its_size():
    # The dense-Hessian limit (agent.py) applies where the Hessian is formed: SDDPG's exact
    # solve. SDDPG-BD (block) and SDDPG-CG (Hessian-vector products) train at any size.
    from stackrl.algos.config import resolve
    from stackrl.algos.deterministic import forms_dense_hessian
    from stackrl.core.networks import Critic

    assert Critic.piecewise_linear  # the rule below assumes it (forms_dense_hessian)
    assert forms_dense_hessian(resolve("sddpg", "standard"))
    assert forms_dense_hessian(resolve("std3", "paper"))
    assert not forms_dense_hessian(resolve("sddpg-bd", "standard"))
    assert not forms_dense_hessian(resolve("sddpg-cg", "standard"))
    assert not forms_dense_hessian(resolve("fsddpg", "standard", solver="exact"))


@pytest.mark.parametrize("o", [2, 3, 4, 8, 9])
def test_spd_block_solve_equals_general_solve(o):
    from stackrl.core.solvers import block_diagonal_solve, spd_block_solve

    rng = np.random.default_rng(o)
    g = rng.normal(size=(20, o, o + 1))
    blocks = g @ g.transpose(0, 2, 1) + 1e-3 * np.eye(o)
    b = rng.normal(size=(20, o))
    np.testing.assert_allclose(
        spd_block_solve(blocks, b), block_diagonal_solve(blocks, b), rtol=1e-8, atol=1e-10
    )
