"""The generic leader direction (``stackelberg_direction``, ``total_derivative_and_info``) for
both followers, against a dense reference built from ``jax.hessian`` / ``jax.jacobian``."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from stackrl.core import stackelberg
from tests.core.problems import (
    by_batch,
    make_problem,
    make_td_problem,
    mode_id,
    n_params,
    paper_functions,
    pi_fn,
    q_fn,
    q_fn_relu,
    q_hessian_relu,
    q_taps,
    q_taps_relu,
    td_functions,
)
from tests.core.reference import reference_direction, reference_leader_direction


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def flat(tree):
    return np.asarray(ravel_pytree(tree)[0])


def rel_err(a, b):
    a, b = flat(a), flat(b)
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


_cache = {}


def direction(objective, residual, theta, w, **options):
    """The function under test, jitted once per (functions, options)."""
    key = (objective, residual, tuple(sorted(options.items())))
    if key not in _cache:
        _cache[key] = jax.jit(
            lambda t, w_: stackelberg.stackelberg_direction(objective, residual, t, w_, **options)
        )
    return _cache[key](theta, w)


MODES = [
    dict(curvature="none"),
    *[
        dict(curvature=c, solver=s)
        for c, s in itertools.product(["hessian", "gauss-newton"], ["exact", "block", "cg"])
    ],
]
BATCHES = [8, 40]  # |w| = 29: B < |w| and B > |w|
GN_EXACT = dict(curvature="gauss-newton", solver="exact")


def followers(seed, batch):
    """Both followers on one random problem: (name, objective, residual, θ, w)."""
    p = make_td_problem(seed, batch=batch)
    objective, residual, _ = td_functions(p)
    _, _, _, y = make_problem(seed, batch=batch)
    paper_obj, paper_res = paper_functions(p.theta, p.w, p.obs, y)
    return [
        ("td", objective, residual, p.theta, p.w),
        ("paper", paper_obj, paper_res, p.theta, p.w),
    ]


@pytest.mark.parametrize("mode, batch", by_batch(MODES, [GN_EXACT]))
def test_every_mode_matches_the_dense_reference_for_both_followers(mode, batch):
    seed = BATCHES.index(batch)  # one random problem per batch size: two in all
    for name, objective, residual, theta, w in followers(seed, batch):
        assert (batch < n_params(w)) == (batch == 8)
        for block_size, damping in [(1, 1e-5), (3, 1e-2)]:
            kw = dict(mode, block_size=block_size, cg_iters=4, damping=damping)
            got = direction(objective, residual, theta, w, **kw)
            want = reference_leader_direction(objective, residual, theta, w, **kw)
            assert rel_err(got, want) < 1e-6, (name, seed, kw)


@pytest.mark.parametrize("mode", [MODES[0], MODES[1], GN_EXACT], ids=mode_id)
def test_the_paper_follower_instance_is_actor_direction(mode):
    # actor_direction (sign -1, per-sample) is the generic direction with r = Q(s, π(s)) - y.
    # One mode per curvature: in every mode each side matches its own dense reference (above
    # and tests/core/test_stackelberg.py), and the two references agree (the last test here).
    theta, w, obs, y = make_problem(2, batch=8)
    objective, residual = paper_functions(theta, w, obs, y)
    kw = dict(mode, block_size=2, cg_iters=4, damping=1e-3)
    got = direction(objective, residual, theta, w, **kw)
    want = jax.jit(lambda *a: stackelberg.actor_direction(q_fn, pi_fn, *a, **kw))(theta, w, obs, y)
    assert rel_err(got, want) < 1e-9


def test_td_follower_correction_is_not_zero_and_target_actor_gives_none():
    # With the live actor in the backup the correction moves D off ∇θJ; with the target actor
    # (y independent of θ) K1 = 0 and D = ∇θJ exactly: why the trainer refuses that preset.
    p = make_td_problem(3, batch=8)
    objective, residual, _ = td_functions(p)
    dpg = direction(objective, residual, p.theta, p.w, curvature="none")
    gn = direction(objective, residual, p.theta, p.w, curvature="gauss-newton", damping=1e-3)
    assert rel_err(gn, dpg) > 1e-2
    fixed = td_functions(p)[2](p.theta)

    def residual_target(theta, w):
        return q_fn(w, p.obs, p.act) - jax.lax.stop_gradient(fixed)

    for curvature in ["hessian", "gauss-newton"]:
        d = direction(objective, residual_target, p.theta, p.w, curvature=curvature)
        np.testing.assert_allclose(flat(d), flat(dpg), rtol=0, atol=1e-14)


FACTORED = [
    dict(curvature="gauss-newton", solver=s, block_size=o)
    for s, o in [("exact", 1), ("block", 1), ("block", 2), ("block", 3), ("cg", 1)]
]


# The blocks at B = 8, the exact solve at both sides of |w|, CG at B = 40.
FACTORED_CASES = by_batch(FACTORED[:4], [FACTORED[0], FACTORED[4]])


@pytest.mark.parametrize("mode, batch", FACTORED_CASES)
def test_factored_td_follower_equals_the_generic_one(mode, batch):
    # Rw from per-layer factors at the buffer's actions (the learner's fast path).
    p = make_td_problem(4, batch=batch)
    objective, residual, _ = td_functions(p)

    def factors(w):
        return q_taps(w, p.obs, p.act).factors

    kw = dict(mode, cg_iters=4, damping=1e-3)
    got = direction(objective, residual, p.theta, p.w, residual_factors=factors, **kw)
    want = reference_leader_direction(objective, residual, p.theta, p.w, **kw)
    assert rel_err(got, want) < 1e-9
    assert rel_err(got, direction(objective, residual, p.theta, p.w, **kw)) < 1e-9


def ensemble_problem(batch, k=2):
    """K critics of one TD problem stacked leaf by leaf, each following through the same
    backup: residuals ``(Q_k(s_i, a_i) - y_i(θ))`` stacked critic by critic, and their
    factors grouped by critic (what SAC's twin critics give the core)."""
    p = make_td_problem(5, batch=batch)
    others = [make_td_problem(6 + j, batch=batch).w for j in range(k - 1)]
    w = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), p.w, *others)
    _, _, backup = td_functions(p)

    def objective(theta, w_):
        return jnp.mean(
            q_fn(jax.tree_util.tree_map(lambda x: x[0], w_), p.obs, pi_fn(theta, p.obs))
        )

    def residual(theta, w_):
        q = jax.vmap(lambda wk: q_fn(wk, p.obs, p.act))(w_)
        return (q - backup(theta)[None, :]).reshape(-1)

    def factors(w_):
        taps = jax.vmap(lambda wk: q_taps(wk, p.obs, p.act))(w_)
        return jax.tree_util.tree_map(
            lambda f: stackelberg.GroupedLeafFactor(f.a, f.d),
            taps.factors,
            is_leaf=lambda x: isinstance(x, stackelberg.LeafFactor),
        )

    return p, w, objective, residual, factors


def test_grouped_factors_are_the_block_diagonal_rows():
    p, w, _, residual, factors = ensemble_problem(batch=6, k=3)
    kinds = lambda x: isinstance(x, stackelberg.GroupedLeafFactor)  # noqa: E731
    leaves = jax.tree_util.tree_leaves(jax.jit(factors)(w), is_leaf=kinds)
    wf, uw = ravel_pytree(w)
    jac = np.asarray(jax.jit(jax.jacobian(lambda x: residual(p.theta, uw(x))))(wf))

    @jax.jit  # every product of one factor in one program (op by op, each would compile)
    def products(f, v, r):
        return f.rows(), f.times(v), f.t_times(r), f.diag(), f.gram(), [f.blocks(o) for o in OS]

    OS = (2, 3, 5)  # 5 does not divide a slice of every array: the blocks cross slices
    rng = np.random.default_rng(0)
    offset, all_rows = 0, []
    for f in leaves:
        n = f.a.shape[0] * f.a.shape[-1] * f.d.shape[-1]  # K·m·n: the rows span every slice
        v, r = rng.normal(size=n), rng.normal(size=18)
        g, fv, ftr, diag, blocks, by_o = products(f, jnp.asarray(v), jnp.asarray(r))
        g = np.asarray(g)
        assert g.shape == (18, n)
        all_rows.append(g)
        np.testing.assert_allclose(fv, g @ v, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(ftr, g.T @ r, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(diag, np.sum(g * g, axis=0), rtol=1e-12, atol=1e-14)
        full = g @ g.T  # block diagonal: gram() is its three 6 x 6 blocks, the rest is zero
        blocks = np.asarray(blocks)
        assert blocks.shape == (3, 6, 6)
        for k in range(3):
            np.testing.assert_allclose(blocks[k], full[6 * k : 6 * k + 6, 6 * k : 6 * k + 6])
            full[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = 0
        assert np.all(full == 0)
        for o, got in zip(OS, by_o, strict=True):
            nb = -(-n // o)
            gp = np.pad(g, ((0, 0), (0, nb * o - n))).reshape(18, nb, o)
            want = np.einsum("rbi,rbj->bij", gp, gp)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
        offset += n
    assert offset == wf.size
    rows = np.concatenate(all_rows, axis=1)
    assert rows.shape == jac.shape == (18, wf.size)
    np.testing.assert_allclose(rows, jac, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(
    "mode, batch",
    [(FACTORED[0], 8), (FACTORED[0], 40), (FACTORED[2], 8), (FACTORED[4], 40)],
    ids=["exact-8", "exact-40", "block2-8", "cg-40"],
)
def test_grouped_factors_give_the_reference_direction(mode, batch):
    # The exact response through K systems of B rows equals the dense reference.
    p, w, objective, residual, factors = ensemble_problem(batch)
    kw = dict(mode, cg_iters=4, damping=1e-3)
    got = direction(objective, residual, p.theta, w, residual_factors=factors, **kw)
    want = reference_leader_direction(objective, residual, p.theta, w, **kw)
    assert rel_err(got, want) < 1e-9


def test_factors_of_mixed_kinds_are_refused():
    p, w, objective, residual, factors = ensemble_problem(8)

    def mixed(w_):  # one array's rows spread block-diagonally as a plain LeafFactor
        out = factors(w_)
        f = out[0]["w"]
        k, b, m = f.a.shape
        a = jnp.einsum("kbi,kj->kbji", f.a, jnp.eye(k)).reshape(k * b, k * m)
        out[0]["w"] = stackelberg.LeafFactor(a, f.d.reshape(k * b, -1))
        return out

    with pytest.raises(ValueError, match="factors of one kind and one row layout"):
        stackelberg.stackelberg_direction(
            objective, residual, p.theta, w, solver="exact", residual_factors=mixed
        )


def test_relu_td_follower_hessian_shortcuts_equal_the_reference():
    # ReLU critic: the closed-form Hessian (exact) and the Gauss-Newton blocks of the Hessian
    # (block, piecewise_linear) give the dense-reference Hessian direction. The Hessian's
    # solves have no branch on the batch, so one B.
    p = make_td_problem(5, batch=8)
    objective, residual, backup = td_functions(p, q=q_fn_relu)
    for solver, block_size in [("exact", 1), ("block", 1), ("block", 3)]:
        kw = dict(curvature="hessian", solver=solver, block_size=block_size, damping=1e-3)
        want = reference_leader_direction(objective, residual, p.theta, p.w, **kw)
        got = direction(
            objective,
            residual,
            p.theta,
            p.w,
            loss_hessian=lambda t, w: q_hessian_relu(w, p.obs, p.act, backup(t)),
            residual_factors=lambda w: q_taps_relu(w, p.obs, p.act).factors,
            piecewise_linear=True,
            **kw,
        )
        assert rel_err(got, want) < 1e-9, (solver, block_size)
    # The residual terms matter: Gauss-Newton is another direction here.
    gn = direction(objective, residual, p.theta, p.w, curvature="gauss-newton", damping=1e-3)
    assert rel_err(gn, want) > 1e-3


@pytest.mark.parametrize(
    "mode",
    [
        dict(curvature="gauss-newton", solver="exact"),
        dict(curvature="gauss-newton", solver="block", block_size=4),
        dict(curvature="gauss-newton", solver="cg", cg_iters=5),
        dict(curvature="hessian", solver="exact"),
        dict(curvature="hessian", solver="cg", cg_iters=10),
    ],
    ids=mode_id,
)
def test_paper_sized_td_follower_matches_dense_reference(mode):
    # HalfCheetah's dimensions, 16x16 networks, B = 100 (|w| = 673).
    p = make_td_problem(6, obs_dim=17, act_dim=6, hidden=(16, 16), batch=100)
    objective, residual, _ = td_functions(p)
    kw = dict(mode, damping=1e-3)
    got = direction(objective, residual, p.theta, p.w, **kw)
    want = reference_leader_direction(objective, residual, p.theta, p.w, **kw)
    assert rel_err(got, want) < 1e-6


def test_jit_vmap_and_float32():
    problems = [make_td_problem(s, batch=8) for s in range(2)]

    def d(p, **kw):
        objective, residual, _ = td_functions(p)
        return stackelberg.stackelberg_direction(objective, residual, p.theta, p.w, **kw)

    kw = dict(curvature="gauss-newton", solver="exact", damping=1e-2)
    singles = [jax.jit(lambda p: d(p, **kw))(p) for p in problems]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *problems)
    batched = jax.jit(jax.vmap(lambda p: d(p, **kw)))(stacked)
    for i, want in enumerate(singles):
        assert rel_err(jax.tree_util.tree_map(lambda x, i=i: x[i], batched), want) < 1e-9
    p32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), problems[0])
    d32 = jax.jit(lambda p: d(p, **kw))(p32)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(d32))
    assert rel_err(d32, singles[0]) < 1e-3


# -- What the exact direction becomes, for each follower ---------------------------------


def _damped(objective, residual, theta, w, damping):
    return flat(
        direction(
            objective, residual, theta, w, curvature="gauss-newton", solver="exact", damping=damping
        )
    )


def test_interpolating_td_critic_direction_is_the_kernel_regression_formula():
    # |w| >= B, λ -> 0: D = ∇θJ + (∂y/∂θ)ᵀ (Rw Rwᵀ)^-1 Rw ∇wJ (docs/method.md §8), and it
    # does not vanish, unlike the paper follower's (property 3).
    for seed in [0, 1]:
        p = make_td_problem(seed, batch=8)
        objective, residual, backup = td_functions(p)
        tf, ut = ravel_pytree(p.theta)
        wf, uw = ravel_pytree(p.w)
        gt, gw = jax.grad(lambda a, b, f=objective, ut=ut, uw=uw: f(ut(a), uw(b)), argnums=(0, 1))(
            tf, wf
        )
        rw = jax.jacobian(lambda b, f=residual, t=p.theta, uw=uw: f(t, uw(b)))(wf)
        dy = jax.jacobian(lambda a, f=backup, ut=ut: f(ut(a)))(tf)  # (B, |θ|)
        c = np.linalg.solve(np.asarray(rw @ rw.T), np.asarray(rw @ gw))
        want = np.asarray(gt) + np.asarray(dy).T @ c
        got = _damped(objective, residual, p.theta, p.w, 1e-12)
        assert np.linalg.norm(got - want) / np.linalg.norm(want) < 1e-5, seed
        assert np.linalg.norm(got) / np.linalg.norm(gt) > 0.1, seed
        # The correction's rows are γ(1 - d_i) ∇θ Q̄(s'_i, π_θ(s'_i)): terminal rows drop out.


def _no_output_bias_q(w, obs, act):
    """The problems' tanh critic without its output bias (its last layer's b is ignored)."""
    x = jnp.concatenate([obs, act], axis=-1)
    for layer in w[:-1]:
        x = jnp.tanh(x @ layer["w"] + layer["b"])
    return (x @ w[-1]["w"])[:, 0]


def test_paper_direction_vanishes_for_b_above_w_with_an_output_bias():
    # Property 3 holds for |w| >= B. For B > |w| the exact response projects u = 1/B onto the
    # column space of G; an output bias puts the all-ones vector there, so D -> 0 anyway, in
    # proportion to λ. Without an output bias D levels off at a nonzero floor (small here:
    # the hidden biases' columns are nearly constant too).
    for seed in [0, 1]:
        theta, w, obs, y = make_problem(seed, hidden=(2,), batch=40)
        assert n_params(w) < 40
        with_bias = paper_functions(theta, w, obs, y)
        without = paper_functions(theta, w, obs, y, q=_no_output_bias_q)
        lams = [1e-4, 1e-7, 1e-10]
        for functions, vanishes in [(with_bias, True), (without, False)]:
            dpg = np.linalg.norm(flat(direction(*functions, theta, w, curvature="none")))
            ratios = [np.linalg.norm(_damped(*functions, theta, w, lam)) / dpg for lam in lams]
            if vanishes:
                assert ratios[2] < 1e-9 and ratios[0] / ratios[2] > 1e5, (seed, ratios)
            else:
                assert ratios[2] > 1e-3 and ratios[2] > 0.5 * ratios[1], (seed, ratios)


# -- The critic as leader (Zheng et al.'s qleader) -------------------------------------------


def critic_leader_functions(p):
    """Leader x = w with objective -L_q(w, θ) (the TD loss, live actor in the backup);
    follower y = θ with loss -J(θ, w)."""
    objective, residual, _ = td_functions(p)

    def leader_objective(w, theta):
        return -jnp.mean(residual(theta, w) ** 2)

    def follower_loss(w, theta):
        return -objective(theta, w)

    return leader_objective, follower_loss


@pytest.mark.parametrize("solver", ["exact", "block", "cg"])
def test_critic_leader_matches_dense_reference(solver):
    # The follower here is θ, so the solve is in θ and nothing depends on the batch.
    for seed in [0, 1]:
        p = make_td_problem(seed, batch=8)
        leader_objective, follower_loss = critic_leader_functions(p)
        kw = dict(solver=solver, block_size=3, cg_iters=6, damping=1e-2)
        got, info = jax.jit(
            lambda w, t, f=leader_objective, g=follower_loss, kw=kw: (
                stackelberg.total_derivative_and_info(f, g, w, t, **kw)
            )
        )(p.w, p.theta)
        want = reference_leader_direction(
            leader_objective, None, p.w, p.theta, curvature="hessian", loss_fn=follower_loss, **kw
        )
        assert rel_err(got, want) < 1e-6, seed
        plain = jax.grad(leader_objective)(p.w, p.theta)
        assert rel_err(info.grad_leader_j, plain) < 1e-12
        assert rel_err(got, plain) > 1e-3  # the correction is there
        assert np.isnan(float(info.cg_residual)) == (solver != "cg")


def test_options_are_checked_with_a_message_naming_the_field():
    p = make_td_problem(0)
    objective, residual, _ = td_functions(p)
    for bad, field in [
        (dict(curvature="fisher"), "curvature"),
        (dict(solver="lu"), "solver"),
        (dict(block_size=0), "block_size"),
        (dict(damping=-1.0), "damping"),
    ]:
        with pytest.raises(ValueError, match=field):
            stackelberg.stackelberg_direction(objective, residual, p.theta, p.w, **bad)

    def bad_factors(w):
        return q_taps(w, p.obs, p.act).factors[:1]

    with pytest.raises(ValueError, match="one LeafFactor per parameter array"):
        stackelberg.stackelberg_direction(
            objective, residual, p.theta, p.w, residual_factors=bad_factors
        )


def test_reference_direction_agrees_with_the_old_reference_on_the_paper_follower():
    # The two dense references are independent code; on the paper follower they agree.
    theta, w, obs, y = make_problem(7, batch=8)
    objective, residual = paper_functions(theta, w, obs, y)
    for curvature in ["hessian", "gauss-newton"]:
        kw = dict(curvature=curvature, solver="exact", damping=1e-3)
        a = reference_leader_direction(objective, residual, theta, w, **kw)
        b = reference_direction(q_fn, pi_fn, theta, w, obs, y, **kw)
        assert rel_err(a, b) < 1e-9
