"""The SAC family: the squashed Gaussian, the soft backup, the temperature, and STSAC's
direction in every curvature x solver against a dense reference built from the learner's own
networks (both critics as the follower, the soft backup through the live actor's sample)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from stackrl.algos.base import Batch
from stackrl.algos.config import ConfigError, resolve
from stackrl.algos.sac import Learner
from stackrl.core.networks import squashed_gaussian
from tests.algos.common import as64, flat, rel_err
from tests.core.reference import block_mask, numpy_cg

OBS, ACT, B = 3, 2, 16
SMALL = dict(actor_hidden=(5,), critic_hidden=(5,))  # |w| = 2 x 36 = 72: 2B = 32 < |w| < 80


def learner(algo="stsac", dtype="float64", **overrides):
    cfg = resolve(algo, "paper", direction_dtype=dtype, **{**SMALL, **overrides})
    return Learner(cfg, OBS, -np.ones(ACT), 2 * np.ones(ACT))


def batch(seed=0, size=B, lead=()):
    rng = np.random.default_rng(seed)
    shape = (*lead, size)
    arrays = (
        rng.normal(size=(*shape, OBS)),
        rng.uniform(-1, 2, (*shape, ACT)),
        rng.normal(size=shape),
        rng.normal(size=(*shape, OBS)),
        (rng.uniform(size=shape) < 0.2).astype(float),
        rng.normal(size=(*shape, 2 * ACT)),
    )
    return Batch(*(jnp.asarray(x, jnp.float32) for x in arrays))


def state_of(lrn, seed=1):
    """A state whose target critics differ from the live ones and whose α is not 1."""
    state = lrn.init(jax.random.PRNGKey(seed))
    noise = jax.tree_util.tree_map(
        lambda x: 0.3 * jax.random.normal(jax.random.PRNGKey(seed + 7), x.shape), state
    )
    return state._replace(
        actor=jax.tree_util.tree_map(jnp.add, state.actor, noise.actor),
        critic=jax.tree_util.tree_map(jnp.add, state.critic, noise.critic),
        log_alpha=jnp.float32(np.log(0.3)),
    )


def test_the_squashed_gaussian_density_integrates_to_one_and_matches_the_naive_formula():
    with jax.enable_x64(True):
        mean, log_std = jnp.array([0.3]), jnp.array([-0.4])
        # The density of a = tanh(u) on (-1, 1), from the change of variables u = atanh(a).
        a = jnp.linspace(-1 + 1e-9, 1 - 1e-9, 400_001)
        u = jnp.arctanh(a)
        xi = (u - mean) / jnp.exp(log_std)
        _, logp = squashed_gaussian(mean, log_std, xi[:, None], -20.0, 2.0)
        density = np.exp(np.asarray(logp))
        assert np.trapezoid(density, np.asarray(a)) == pytest.approx(1.0, abs=1e-4)
        naive = -0.5 * xi**2 - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(u) ** 2)
        inner = slice(1000, -1000)  # where the naive 1 - tanh² is not rounding
        np.testing.assert_allclose(np.asarray(logp)[inner], np.asarray(naive)[inner], rtol=1e-8)
        # The log std is clipped to its bounds: a huge one acts as log_std_max.
        big, _ = squashed_gaussian(mean, jnp.array([50.0]), jnp.array([1.0]), -20.0, 2.0)
        np.testing.assert_allclose(big, np.tanh(0.3 + np.exp(2.0)))


def test_the_soft_backup_is_the_clipped_double_q_minus_alpha_log_pi_of_the_live_sample():
    lrn = learner("sac", dtype="float32")
    state, b = state_of(lrn), batch()
    alpha = 0.3
    y = jax.jit(lrn.backup)(state.actor, state.critic_target, alpha, b)
    xi_next = np.asarray(b.noise, np.float64)[:, ACT:]
    mean, log_std = lrn.actor.apply(state.actor, b.next_obs)
    log_std = np.clip(np.asarray(log_std, np.float64), -20, 2)
    u = np.asarray(mean, np.float64) + np.exp(log_std) * xi_next
    act = lrn.center + lrn.half_range * np.tanh(u)
    logp = np.sum(
        -0.5 * xi_next**2 - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(u) ** 2), -1
    )
    q = np.stack(
        [
            np.asarray(
                lrn.critic.apply(
                    jax.tree_util.tree_map(lambda x, k=k: x[k], state.critic_target),
                    b.next_obs,
                    act,
                )
            )
            for k in range(2)
        ]
    )
    want = np.asarray(b.rew) + 0.99 * (1 - np.asarray(b.term)) * (q.min(0) - alpha * logp)
    np.testing.assert_allclose(np.asarray(y), want, rtol=1e-4, atol=1e-4)
    # Held fixed for the critic step, a function of θ for the TD follower.
    grad = jax.jit(jax.grad(lambda th: jnp.sum(lrn.backup(th, state.critic_target, alpha, b))))(
        state.actor
    )
    assert np.all(flat(grad) == 0)
    grad = jax.jit(
        jax.grad(
            lambda th: jnp.sum(lrn.backup(th, state.critic_target, alpha, b, differentiable=True))
        )
    )(state.actor)
    assert np.linalg.norm(flat(grad)) > 0


def test_the_soft_backup_s_theta_derivative_is_that_of_the_formula_entropy_term_included():
    # The TD follower's K1 is built from ∂y/∂θ: here the learner's directional derivative of y
    # against a central finite difference of the backup written out from the networks alone
    # (the live sample's action and its log-density, twin target critics), in float64; a
    # stop-gradient on either path (the target critics' input or α log π) would fail it.
    lrn = learner("sac")
    state, b = state_of(lrn), batch()
    with jax.enable_x64(True):
        theta, target, b64 = as64((state.actor, state.critic_target, b))
        alpha = jnp.float64(0.3)
        xi_next = b64.noise[:, ACT:]

        def by_hand(th):
            mean, log_std = lrn.actor.apply(th, b64.next_obs)
            log_std = jnp.clip(log_std, -20.0, 2.0)
            u = mean + jnp.exp(log_std) * xi_next
            act = jnp.asarray(lrn.center) + jnp.asarray(lrn.half_range) * jnp.tanh(u)
            logp = jnp.sum(
                -0.5 * xi_next**2
                - log_std
                - 0.5 * jnp.log(2 * jnp.pi)
                - jnp.log1p(-(jnp.tanh(u) ** 2)),
                -1,
            )
            q = jnp.stack(
                [
                    lrn.critic.apply(
                        jax.tree_util.tree_map(lambda x, k=k: x[k], target), b64.next_obs, act
                    )
                    for k in range(2)
                ]
            )
            return b64.rew + 0.99 * (1 - b64.term) * (q.min(0) - alpha * logp)

        tf, unflat = ravel_pytree(theta)
        v = jax.random.normal(jax.random.PRNGKey(3), tf.shape, jnp.float64)
        eps = 1e-6
        hand = jax.jit(lambda t: by_hand(unflat(t)))
        fd = (hand(tf + eps * v) - hand(tf - eps * v)) / (2 * eps)
        dy = jax.jit(
            lambda a, t: jax.jvp(
                lambda t: lrn.backup(unflat(t), target, a, b64, differentiable=True), (t,), (v,)
            )[1]
        )
        got = dy(alpha, tf)
        np.testing.assert_allclose(np.asarray(got), np.asarray(fd), rtol=1e-6, atol=1e-8)
        # The entropy term's share of it is not negligible (else the check would not see it).
        without = dy(jnp.float64(0.0), tf)
        assert np.linalg.norm(np.asarray(got - without)) > 0.1 * np.linalg.norm(np.asarray(got))


def test_stsac_direction_is_the_derivative_of_j_at_the_solved_follower():
    # The implicit-function step itself, without the reference's formula: with the exact
    # Hessian and damping λ, D is dJ(θ, w*(θ))/dθ for the follower w*(θ) = argmin_w L(θ, w) +
    # (λ/2)|w - w̄|², with w̄ chosen so that the current w is its minimiser at θ. w* is solved by
    # Newton's method at θ ± εv, and the central difference of J along v must be D·v; a flipped
    # sign, a wrong cross term or a wrong K2 all fail it.
    lam = 0.5
    lrn = learner("stsac", curvature="hessian", solver="exact", damping=lam)
    state, b = state_of(lrn), batch()
    with jax.enable_x64(True):
        theta, w, target, b64 = as64((state.actor, state.critic, state.critic_target, b))
        alpha = jnp.exp(jnp.asarray(state.log_alpha, jnp.float64))
        got, grad_j, *_ = jax.jit(lrn.direction)(theta, w, target, alpha, b64)
        tf, ut = ravel_pytree(theta)
        w0, uw = ravel_pytree(w)

        def loss(t, wf):  # the critics' TD loss, Σ_k mean_i (Q_k - y(θ))²
            y = lrn.backup(ut(t), target, alpha, b64, differentiable=True)
            return jnp.sum(jnp.mean((lrn.q_all(uw(wf), b64.obs, b64.act) - y[None]) ** 2, 1))

        w_bar = w0 + jax.grad(loss, 1)(tf, w0) / lam

        def prox(t, wf):
            return loss(t, wf) + 0.5 * lam * jnp.sum((wf - w_bar) ** 2)

        @jax.jit
        def solved_j(t):
            wf = w0
            for _ in range(8):
                wf = wf - jnp.linalg.solve(jax.hessian(prox, 1)(t, wf), jax.grad(prox, 1)(t, wf))
            return lrn.objective(ut(t), uw(wf), alpha, b64)[0], jnp.linalg.norm(
                jax.grad(prox, 1)(t, wf)
            )

        v = jax.random.normal(jax.random.PRNGKey(5), tf.shape, jnp.float64)
        eps = 1e-5
        (jp, rp), (jm, rm) = solved_j(tf + eps * v), solved_j(tf - eps * v)
        assert max(float(rp), float(rm)) < 1e-10  # the follower is solved
        fd = (jp - jm) / (2 * eps)
        d_v, g_v = float(flat(got) @ np.asarray(v)), float(flat(grad_j) @ np.asarray(v))
        assert d_v == pytest.approx(float(fd), rel=1e-5)
        assert abs(d_v - g_v) > 1e-2 * abs(d_v)  # the correction moves D·v off ∇θJ·v


MODES = [
    dict(curvature="gauss-newton", solver="exact"),
    dict(curvature="gauss-newton", solver="block", block_size=1),
    dict(curvature="gauss-newton", solver="block", block_size=3),
    dict(curvature="gauss-newton", solver="cg", cg_iters=6),
    dict(curvature="hessian", solver="exact"),
    dict(curvature="hessian", solver="block", block_size=2),
    dict(curvature="hessian", solver="cg", cg_iters=6),
]


def _mode_id(mode, size):
    short = {"gauss-newton": "gn", "hessian": "hess"}[mode["curvature"]]
    extra = mode.get("block_size", mode.get("cg_iters", ""))
    return f"{short}-{mode['solver']}{extra}-B{size}"


# The exact solves (and the Hessian's blocks) compile the longest: 20-30 s each, the slow tier.
CASES = [
    pytest.param(
        m,
        n,
        id=_mode_id(m, n),
        marks=[],
    )
    for m, n in [(m, B) for m in MODES] + [(MODES[0], 40), (MODES[4], 40)]
]


@functools.cache
def dense_reference(curvature: str, size: int):
    """``∇θJ, ∇wJ, K1, K2`` of the follower loss Σ_k mean_i (Q_k(s_i, a_i) - y_i(θ))² (both
    critics), built from its own second derivatives (Hessian) or from the per-critic residual
    Jacobians, (2/B) Σ_k Rθ_kᵀ Rw_k and (2/B) Σ_k Rw_kᵀ Rw_k (Gauss-Newton), in float64; one
    jitted computation per curvature and batch size (the solvers share it)."""
    lrn = learner("stsac")
    state, b = state_of(lrn), batch(size=size)
    with jax.enable_x64(True):
        alpha = jnp.exp(jnp.asarray(state.log_alpha, jnp.float64))
        theta, w, target, b64 = as64((state.actor, state.critic, state.critic_target, b))
        tf, ut = ravel_pytree(theta)
        wf, uw = ravel_pytree(w)

        def objective(t, w_):
            act, logp = lrn.sample(ut(t), b64.obs, b64.noise[:, :ACT])
            q = jnp.min(lrn.q_all(uw(w_), b64.obs, act), axis=0)
            return jnp.mean(q - alpha * logp)

        def residuals(t, w_):  # (2, B)
            y = lrn.backup(ut(t), target, alpha, b64, differentiable=True)
            return lrn.q_all(uw(w_), b64.obs, b64.act) - y[None]

        def loss(t, w_):
            return jnp.sum(jnp.mean(residuals(t, w_) ** 2, axis=1))

        @jax.jit
        def matrices(tf, wf):
            gt, gw = jax.grad(objective, argnums=(0, 1))(tf, wf)
            if curvature == "hessian":
                k1 = jax.jacobian(jax.grad(loss, argnums=1), argnums=0)(tf, wf).T
                k2 = jax.hessian(loss, argnums=1)(tf, wf)
            else:
                rt = jax.jacobian(lambda t: residuals(t, wf).reshape(-1))(tf)
                rw = jax.jacobian(lambda w_: residuals(tf, w_).reshape(-1))(wf)
                k1, k2 = (2.0 / size) * rt.T @ rw, (2.0 / size) * rw.T @ rw
            return gt, gw, k1, k2

        return tuple(np.asarray(x) for x in matrices(tf, wf))


@pytest.mark.parametrize("mode, size", CASES)
def test_stsac_direction_is_the_dense_reference(mode, size):
    # The learner's direction (factored Gauss-Newton, Gauss-Newton blocks for the Hessian's,
    # Hessian-vector products) against the dense reference, for 2B < |w| and 2B > |w|.
    lam = 1e-3
    lrn = learner("stsac", damping=lam, **mode)
    state, b = state_of(lrn), batch(size=size)
    alpha = jnp.exp(state.log_alpha)
    with jax.enable_x64(True):
        got, grad_j, *_ = jax.jit(lrn.direction)(
            state.actor, state.critic, state.critic_target, alpha, b
        )
    gt, gw, k1, k2 = dense_reference(mode["curvature"], size)
    if mode["solver"] == "block":
        k2 = k2 * block_mask(state.critic, mode["block_size"])
    a = k2 + lam * np.eye(k2.shape[0])
    x = numpy_cg(a, gw, mode["cg_iters"]) if mode["solver"] == "cg" else np.linalg.solve(a, gw)
    want = gt - k1 @ x
    assert rel_err(grad_j, gt) < 1e-6
    assert np.linalg.norm(flat(got) - want) / np.linalg.norm(want) < 1e-6
    assert np.linalg.norm(want - gt) / np.linalg.norm(gt) > 1e-3  # the correction is there


def test_sac_without_a_curvature_takes_the_reparameterised_gradient_and_tunes_alpha():
    lrn = learner("sac", dtype="float32")
    state, b = state_of(lrn), batch()
    alpha = jnp.exp(state.log_alpha)
    d, g, *_ = jax.jit(lrn.direction)(state.actor, state.critic, state.critic_target, alpha, b)
    want = jax.jit(jax.grad(lambda th: lrn.objective(th, state.critic, alpha, b)[0]))(state.actor)
    np.testing.assert_allclose(flat(d), flat(want), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(flat(d), flat(g))
    # The temperature's Adam step moves log α against the entropy gap: up when the policy's
    # entropy is below the target -|A|, down when above (SB3's loss).
    y = jax.jit(lrn.backup)(state.actor, state.critic_target, alpha, b)
    new, metrics = jax.jit(lrn._actor_step)(state, b, y, state.critic)
    _, (logp, _) = jax.jit(lrn.objective)(state.actor, state.critic, alpha, b)
    entropy = -float(jnp.mean(logp))
    assert float(metrics["entropy"]) == pytest.approx(entropy, rel=1e-5)
    moved = float(new.log_alpha - state.log_alpha)
    assert moved != 0 and np.sign(moved) == np.sign(lrn.target_entropy - entropy)
    fixed = learner("sac", dtype="float32", autotune=False)
    kept, _ = jax.jit(fixed._actor_step)(state, b, y, state.critic)
    assert float(kept.log_alpha) == float(state.log_alpha)


def test_a_sac_burst_updates_every_player_and_polyaks_the_target_critics():
    lrn = learner("sac", dtype="float32", tau=0.5)
    state = state_of(lrn)
    before = jax.tree_util.tree_map(np.asarray, state)
    b = batch(lead=(3, 1))
    new, metrics = lrn.burst(state, b)
    assert bool(metrics["params_finite"]) and metrics["critic_loss"].shape == (3,)
    for name in ("actor", "critic", "critic_target", "log_alpha"):
        assert rel_err(getattr(new, name), getattr(before, name)) > 1e-4, name
    assert int(new.grad_steps) == 3
    assert np.all(np.asarray(metrics["actor_updated"]) == 1)  # policy_delay 1
    # tau 0.5: after one gradient step the target is halfway to the updated critic.
    one, _ = learner("sac", dtype="float32", tau=0.5).burst(
        jax.tree_util.tree_map(jnp.asarray, before), batch(lead=(1, 1))
    )
    halfway = jax.tree_util.tree_map(
        lambda c, t: 0.5 * c + 0.5 * t, one.critic, before.critic_target
    )
    assert rel_err(one.critic_target, halfway) < 1e-6


def test_the_policy_acts_with_the_mean_or_a_sample():
    lrn = learner("sac", dtype="float32")
    state = state_of(lrn)
    act = lrn.policy(state)
    obs = np.random.default_rng(0).normal(size=(7, OBS)).astype(np.float32)
    mean = np.asarray(lrn.mean_action(state.actor, obs))
    np.testing.assert_allclose(act(obs, None), mean, rtol=1e-5, atol=1e-6)
    rng = np.random.default_rng(3)
    samples = np.stack([act(obs, rng) for _ in range(200)])
    assert np.all(samples >= -1) and np.all(samples <= 2)
    assert samples.std(axis=0).min() > 1e-3  # it explores
    # The same normals give the learner's own sample.
    xi = np.random.default_rng(5).standard_normal((7, ACT), dtype=np.float32)
    want, _ = lrn.sample(state.actor, obs, xi)
    got = act(obs, np.random.default_rng(5))
    np.testing.assert_allclose(got, np.asarray(want), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(follower="paper"), "--follower=td"),
        (dict(follower="actor"), "--follower=td"),
        (dict(estimator="batch-mean", curvature="gauss-newton"), "field of the deterministic"),
        (dict(expl_noise=0.3), "--expl-noise=0.3 is a field of the deterministic family"),
        (dict(log_std_min=3.0), "must be below"),
        (dict(alpha=0.0), "--alpha=0.0"),
    ],
)
def test_the_sac_family_refuses_what_it_does_not_define(overrides, message):
    with pytest.raises(ConfigError, match=message):
        resolve("stsac", "paper", **overrides)


def test_the_sac_presets_are_configuration():
    sac, stsac, zheng = (resolve(a, "standard") for a in ("sac", "stsac", "stsac-zheng"))
    assert (sac.actor_lr, sac.critic_lr, sac.alpha_lr, sac.batch_size) == (3e-4, 1e-3, 1e-3, 256)
    assert (sac.start_steps, sac.update_after, sac.update_every, sac.policy_delay) == (
        5000,
        5000,
        1,
        1,
    )
    assert sac.curvature == "none" and stsac.follower == "td" and stsac.solver == "exact"
    assert zheng.alpha == 0.2 and not zheng.autotune and zheng.cg_iters == 10
    assert zheng.damping == 0 and zheng.simultaneous and zheng.curvature == "hessian"
    paper = resolve("sac", "paper")
    assert paper.actor_hidden == (16, 16) and paper.update_every == 50 and paper.batch_size == 100


def test_ensemble_factors_are_the_residuals_jacobian():
    # The critics' per-layer factors, grouped by critic, are the Jacobian in w of the
    # stacked residuals sqrt(2) (Q_k(s_i, a_i) - y_i), row for row.
    from stackrl.algos.sac import ensemble_factors
    from stackrl.core.stackelberg import GroupedLeafFactor as LeafFactor

    lrn = learner("stsac", dtype="float32")
    state, b = state_of(lrn), batch()
    root = np.sqrt(2.0)
    factors = jax.jit(lambda c: ensemble_factors(c, b.obs, b.act, root))(state.critic)
    leaves = jax.tree_util.tree_leaves(factors, is_leaf=lambda x: isinstance(x, LeafFactor))
    rows = np.concatenate([np.asarray(f.rows()) for f in leaves], axis=1)
    wf, uw = ravel_pytree(state.critic)
    y = jnp.zeros(B)
    jac = jax.jit(jax.jacobian(lambda w: root * (lrn.q_all(uw(w), b.obs, b.act) - y).reshape(-1)))(
        wf
    )
    assert rows.shape == jac.shape == (2 * B, wf.size)
    np.testing.assert_allclose(rows, np.asarray(jac), rtol=1e-5, atol=1e-6)
    # Critic 0's rows are zero on critic 1's parameters.
    first = np.concatenate(
        [np.asarray(f.rows())[:B].reshape(B, 2, -1)[:, 1] for f in leaves], axis=1
    )
    assert np.all(first == 0)


def test_a_deterministic_algorithm_refuses_the_sac_familys_fields():
    with pytest.raises(ConfigError, match="--alpha=0.5 is a field of the sac family"):
        resolve("td3", "paper", alpha=0.5)
    with pytest.raises(ConfigError, match="--log-std-min=-5.0 is a field of the sac family"):
        resolve("std3-td", "paper", log_std_min=-5.0)
