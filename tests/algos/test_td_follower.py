"""The learner's TD-follower and critic-leader updates against dense references built from the
learner's own networks and backup (TD3: twin target critics, clipped smoothing noise)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stackrl.algos.base import Batch
from stackrl.algos.config import ConfigError, resolve
from stackrl.algos.deterministic import Learner
from stackrl.core.losses import critic_loss
from tests.algos.common import as64, flat, rel_err
from tests.core.reference import reference_leader_direction

OBS, ACT, B = 3, 2, 24
SMALL = dict(actor_hidden=(6,), critic_hidden=(6,))  # |w| = 43 > B; B > |w| below


def learner(algo, dtype="float64", **overrides):
    cfg = resolve(algo, "paper", direction_dtype=dtype, **{**SMALL, **overrides})
    return Learner(cfg, OBS, -np.ones(ACT), 2 * np.ones(ACT))


def batch(seed=0, size=B, grad_steps=None):
    rng = np.random.default_rng(seed)
    lead = (size,) if grad_steps is None else (grad_steps, 1, size)
    arrays = (
        rng.normal(size=(*lead, OBS)),
        rng.uniform(-1, 2, (*lead, ACT)),
        rng.normal(size=lead),
        rng.normal(size=(*lead, OBS)),
        (rng.uniform(size=lead) < 0.2).astype(float),
        rng.normal(size=(*lead, ACT)),
    )
    return Batch(*(jnp.asarray(x, jnp.float32) for x in arrays))


def trained_state(lrn, seed=1):
    """A state whose target networks differ from the live ones (a few random steps)."""
    state = lrn.init(jax.random.PRNGKey(seed))
    noise = jax.tree_util.tree_map(
        lambda x: 0.3 * jax.random.normal(jax.random.PRNGKey(seed + 7), x.shape), state
    )
    return state._replace(
        actor=jax.tree_util.tree_map(jnp.add, state.actor, noise.actor),
        critic=jax.tree_util.tree_map(jnp.add, state.critic, noise.critic),
    )


MODES = [
    dict(curvature="gauss-newton", solver="exact"),
    dict(curvature="gauss-newton", solver="block", block_size=1),
    dict(curvature="gauss-newton", solver="block", block_size=4),
    dict(curvature="gauss-newton", solver="cg", cg_iters=6),
    dict(curvature="hessian", solver="exact"),
    dict(curvature="hessian", solver="block", block_size=3),
    dict(curvature="hessian", solver="cg", cg_iters=6),
]


# TD3's backup (twin targets, smoothing, clip) in every mode at B < |w|; DDPG's at B > |w|
# (|w| = 43) in the modes whose solve changes with it (exact: |w| x |w| instead of B x B).
CASES = [("std3-td", B, mode) for mode in MODES] + [
    ("sddpg-td", 60, MODES[0]),
    ("sddpg-td", 60, MODES[2]),
    ("sddpg-td", 60, MODES[4]),
]


@pytest.mark.parametrize(
    "base, size, mode",
    CASES,
    ids=lambda c: "-".join(map(str, c.values())) if isinstance(c, dict) else str(c),
)
def test_td_direction_is_the_dense_reference_of_the_learners_own_backup(base, size, mode):
    # The factored path (Rw from the critic's per-layer factors at the buffer's actions, the
    # closed-form ReLU Hessian, Gauss-Newton blocks for the Hessian's) against jax.hessian /
    # jax.jacobian of the flattened problem, in float64, for B < |w| and B > |w|.
    lrn = learner(base, damping=1e-3, **mode)
    state, b = trained_state(lrn), batch(size=size)
    w = jax.tree_util.tree_map(lambda x: x[0], state.critic)
    with jax.enable_x64(True):
        got, grad_j, *_ = jax.jit(lrn.td_direction)(state.actor, w, state.critic_target, b)
        actor, w64, target, b64 = as64((state.actor, w, state.critic_target, b))

        def objective(theta, w_):
            return jnp.mean(lrn.q(w_, b64.obs, lrn.pi(theta, b64.obs)))

        def residual(theta, w_):
            y = lrn.backup(theta, target, b64, differentiable=True)
            return lrn.q(w_, b64.obs, b64.act) - y

        want = reference_leader_direction(objective, residual, actor, w64, damping=1e-3, **mode)
        dpg = jax.grad(objective)(actor, w64)
    assert rel_err(got, want) < 1e-6
    assert rel_err(grad_j, dpg) < 1e-6
    assert rel_err(got, dpg) > 1e-3  # the correction is there


def test_td3_follower_holds_the_smoothing_noise_and_takes_the_clipped_minimum():
    # The backup through the live actor: min of the two target critics at the clipped,
    # smoothed next action, with the batch's noise; differentiable in θ only when asked.
    lrn = learner("std3-td", dtype="float32")
    state, b = trained_state(lrn), batch()
    cfg = lrn.cfg
    half = (lrn.high - lrn.low) / 2

    def by_hand(theta, b=b, target=state.critic_target):
        # The backup written out from the networks alone (not through Learner.backup).
        eps = jnp.clip(b.noise * cfg.target_noise, -cfg.noise_clip, cfg.noise_clip) * half
        a = jnp.clip(lrn.pi(theta, b.next_obs) + eps, lrn.low, lrn.high)
        q = jnp.min(lrn.q_all(target, b.next_obs, a), axis=0)
        return b.rew + cfg.gamma * (1 - b.term) * q

    want = by_hand(state.actor)
    got = lrn.backup(state.actor, state.critic_target, b)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-6)
    # Its θ-derivative is that formula's, in float64, on a batch where the action clip holds
    # some components at a bound and where the minimum is Q2 for some rows, so that a
    # straight-through clip or a minimum whose gradient always takes Q1 would fail it.
    with jax.enable_x64(True):
        actor, target, b64 = as64((state.actor, state.critic_target, b))
        smoothed = lrn.pi(actor, b64.next_obs) + jnp.clip(
            b64.noise * cfg.target_noise, -cfg.noise_clip, cfg.noise_clip
        ) * jnp.asarray(half)
        a = jnp.clip(smoothed, lrn.low, lrn.high)
        assert np.any(np.asarray(a != smoothed)) and np.any(np.asarray(a == smoothed))
        q = np.asarray(lrn.q_all(target, b64.next_obs, a))
        assert np.any(q[1] < q[0]) and np.any(q[0] < q[1])
        ours = jax.jit(jax.jacobian(lambda t: lrn.backup(t, target, b64, True)))(actor)
        theirs = jax.jit(jax.jacobian(lambda t: by_hand(t, b64, target)))(actor)
        np.testing.assert_allclose(flat(ours), flat(theirs), rtol=1e-10, atol=1e-12)
    grad = jax.grad(lambda t: jnp.sum(lrn.backup(t, state.critic_target, b, True)))(state.actor)
    assert np.linalg.norm(flat(grad)) > 0
    stopped = jax.grad(lambda t: jnp.sum(lrn.backup(t, state.critic_target, b)))(state.actor)
    assert np.linalg.norm(flat(stopped)) == 0
    # A terminal transition's target does not depend on the actor: its row of ∂y/∂θ is 0.
    rows = jax.jacobian(lambda t: lrn.backup(t, state.critic_target, b, True))(state.actor)
    rows = np.concatenate(
        [np.asarray(x).reshape(B, -1) for x in jax.tree_util.tree_leaves(rows)], axis=1
    )
    terminal = np.asarray(b.term) == 1
    assert terminal.any() and (~terminal).any()
    assert np.all(rows[terminal] == 0) and np.all(np.abs(rows[~terminal]).sum(axis=1) > 0)


@pytest.mark.parametrize("backup_actor", ["target", "live"])
def test_the_critic_step_uses_the_configured_backup_actor(backup_actor):
    lrn = learner("td3", dtype="float32", backup_actor=backup_actor)
    state, b = trained_state(lrn), batch()
    _, (_, y, _) = lrn._critic_step(state, b)
    live = lrn.backup(state.actor, state.critic_target, b)
    target = lrn.backup(state.actor_target, state.critic_target, b)
    assert np.max(np.abs(np.asarray(live - target))) > 1e-3
    np.testing.assert_array_equal(
        np.asarray(y), np.asarray(live if backup_actor == "live" else target)
    )


@pytest.mark.parametrize("twin", [False, True], ids=["one-critic", "twin-critics"])
@pytest.mark.parametrize("solver", ["exact", "cg"])
def test_critic_leader_gradient_is_the_dense_reference(solver, twin):
    # The critic's step with the actor as best-responding follower: its descent gradient is
    # -D = ∇wL_q - (∂²L_π/∂w∂θ)(∂²L_π/∂θ² + λI)^-1 ∇θL_q, L_π = -J (Zheng et al.'s qleader);
    # with twin critics the leader is both critics' TD loss and the follower's J is on Q1.
    lrn = learner(
        "stddpg-zheng-critic-leads",
        solver=solver,
        cg_iters=8,
        damping=1e-2,
        damping_decay=0.0,
        twin_critics=twin,
    )
    state, b = trained_state(lrn), batch()
    with jax.enable_x64(True):
        loss, grad, info = jax.jit(lrn._critic_leader_gradient)(state, b)
        critic, actor, target, b64 = as64((state.critic, state.actor, state.critic_target, b))

        def leader_objective(c, theta):
            y = lrn.backup(theta, target, b64, differentiable=True)
            return -critic_loss(lrn.q_all(c, b64.obs, b64.act), y)

        def follower_loss(c, theta):
            q1 = jax.tree_util.tree_map(lambda x: x[0], c)
            return -jnp.mean(lrn.q(q1, b64.obs, lrn.pi(theta, b64.obs)))

        want = reference_leader_direction(
            leader_objective,
            None,
            critic,
            actor,
            curvature="hessian",
            solver=solver,
            cg_iters=8,
            damping=1e-2,
            loss_fn=follower_loss,
        )
        plain = jax.grad(leader_objective)(critic, actor)
    assert lrn.n_critics == (2 if twin else 1)
    assert rel_err(jax.tree_util.tree_map(jnp.negative, grad), want) < 1e-6
    assert rel_err(want, plain) > 1e-3
    assert float(loss) == pytest.approx(-float(leader_objective(critic, actor)), rel=1e-6)
    assert np.isfinite(float(info["cg_residual"])) == (solver == "cg")


def test_simultaneous_takes_the_actor_direction_at_the_critic_before_its_step():
    # The second gradient step (Adam's first is about lr * sign(D), blind to the difference):
    # the actor's new parameters equal Adam's step on -D computed at the pre-update critic
    # (simultaneous) or at the updated one (not); the two directions differ.
    for simultaneous in (True, False):
        lrn = learner("sddpg-td", dtype="float32", simultaneous=simultaneous)
        step = jax.jit(lrn._burst)
        state, _ = step(trained_state(lrn), batch(seed=3, grad_steps=1))
        bs = batch(grad_steps=1)
        new, _ = step(jax.tree_util.tree_map(jnp.copy, state), bs)
        b = jax.tree_util.tree_map(lambda x: x[0, 0], bs)
        after, _ = jax.jit(lrn._critic_step)(state, b)
        td_direction = jax.jit(lrn.td_direction)
        directions = {
            seen: td_direction(
                state.actor, jax.tree_util.tree_map(lambda x: x[0], c), state.critic_target, b
            )[0]
            for seen, c in [("before", state.critic), ("after", after.critic)]
        }
        assert rel_err(directions["before"], directions["after"]) > 1e-3
        d = directions["before" if simultaneous else "after"]
        updates, _ = lrn.actor_tx.update(
            jax.tree_util.tree_map(jnp.negative, d), state.actor_opt, state.actor
        )
        want = jax.tree_util.tree_map(jnp.add, state.actor, updates)
        np.testing.assert_allclose(flat(new.actor), flat(want), rtol=0, atol=1e-6)
        other = directions["after" if simultaneous else "before"]
        updates, _ = lrn.actor_tx.update(
            jax.tree_util.tree_map(jnp.negative, other), state.actor_opt, state.actor
        )
        wrong = jax.tree_util.tree_map(jnp.add, state.actor, updates)
        assert np.max(np.abs(flat(new.actor) - flat(wrong))) > 1e-5


def test_damping_schedule_decays_with_gradient_steps_and_both_players_see_the_same_step():
    kw = dict(dtype="float32", solver="cg", cg_iters=5, damping=1e-1, damping_decay=100.0)
    lrn = learner("sddpg-td", **kw)
    assert float(lrn.damping(jnp.int32(0))) == pytest.approx(1e-1)
    assert float(lrn.damping(jnp.int32(100))) == pytest.approx(1e-1 * np.exp(-1), rel=1e-6)
    assert learner("sddpg-td", dtype="float32", damping=1e-2).damping(jnp.int32(100)) == 1e-2
    fixed_kw = dict(dtype="float32", solver="cg", cg_iters=5)

    def closest(distance):
        """The step g in 298..300 whose damping 0.1 exp(-g/100) is nearest by ``distance``."""
        errs = {g: distance(0.1 * np.exp(-g / 100)) for g in (298, 299, 300)}
        assert distance(0.1) > 100 * errs[299]  # the schedule is used
        return min(errs, key=errs.get)

    # The actor's step of gradient step 300 (grad_steps already counts it) is damped as after
    # 299 steps ...
    state, b = trained_state(lrn), batch()
    w = jax.tree_util.tree_map(lambda x: x[0], state.critic)
    _, metrics = jax.jit(lrn._actor_step)(
        state._replace(grad_steps=jnp.int32(300)), b, jnp.zeros(B), state.critic
    )
    td = jax.jit(lrn.td_direction)

    def actor_distance(lam):
        d = np.linalg.norm(flat(td(state.actor, w, state.critic_target, b, lam)[0]))
        return abs(d - float(metrics["d_norm"])) / d

    assert closest(actor_distance) == 299
    # ... and so is the critic leader's step inside the same gradient step (grad_steps = 299
    # there, before the count is raised).
    leader = learner("stddpg-zheng-critic-leads", **kw)
    state = trained_state(leader)._replace(grad_steps=jnp.int32(299))
    _, grad, _ = jax.jit(leader._critic_leader_gradient)(state, b)

    def leader_distance(lam):
        fixed = learner("stddpg-zheng-critic-leads", damping=float(lam), **fixed_kw)
        return rel_err(grad, jax.jit(fixed._critic_leader_gradient)(state, b)[1])

    assert closest(leader_distance) == 299


def test_the_critic_leader_actor_takes_the_plain_dpg_step_at_the_pre_update_critic():
    lrn = learner("stddpg-zheng-critic-leads", dtype="float32", damping=1e-2)
    step = jax.jit(lrn._burst)
    state, _ = step(trained_state(lrn), batch(seed=3, grad_steps=1))
    bs = batch(grad_steps=1)
    new, _ = step(jax.tree_util.tree_map(jnp.copy, state), bs)
    b = jax.tree_util.tree_map(lambda x: x[0, 0], bs)
    w = jax.tree_util.tree_map(lambda x: x[0], state.critic)  # simultaneous: before its step
    dpg = jax.grad(lambda t: jnp.mean(lrn.q(w, b.obs, lrn.pi(t, b.obs))))(state.actor)
    updates, _ = lrn.actor_tx.update(
        jax.tree_util.tree_map(jnp.negative, dpg), state.actor_opt, state.actor
    )
    want = jax.tree_util.tree_map(jnp.add, state.actor, updates)
    np.testing.assert_allclose(flat(new.actor), flat(want), rtol=0, atol=1e-6)
    # (not the step at the critic after its update, which moves it elsewhere)
    w_after = jax.tree_util.tree_map(lambda x: x[0], new.critic)
    late = jax.grad(lambda t: jnp.mean(lrn.q(w_after, b.obs, lrn.pi(t, b.obs))))(state.actor)
    updates, _ = lrn.actor_tx.update(
        jax.tree_util.tree_map(jnp.negative, late), state.actor_opt, state.actor
    )
    wrong = jax.tree_util.tree_map(jnp.add, state.actor, updates)
    assert np.max(np.abs(flat(new.actor) - flat(wrong))) > 1e-5
    # ... while the critic's step is Adam on the leader's corrected gradient, not on the plain
    # TD gradient.
    _, corrected, _ = jax.jit(lrn._critic_leader_gradient)(state, b)
    y = lrn.backup(state.actor, state.critic_target, b)
    plain = jax.grad(lambda c: critic_loss(lrn.q_all(c, b.obs, b.act), y))(state.critic)
    after = {}
    for name, grad in [("corrected", corrected), ("plain", plain)]:
        updates, _ = lrn.critic_tx.update(grad, state.critic_opt, state.critic)
        after[name] = jax.tree_util.tree_map(jnp.add, state.critic, updates)
    np.testing.assert_allclose(flat(new.critic), flat(after["corrected"]), rtol=0, atol=1e-6)
    assert np.max(np.abs(flat(new.critic) - flat(after["plain"]))) > 1e-5


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(algo="sddpg-td", backup_actor="target"), "K1 is 0"),
        (dict(algo="stddpg-zheng-critic-leads", curvature="gauss-newton"), "not a sum of squares"),
        (dict(algo="std3-td", estimator="batch-mean"), "per-sample"),
        (dict(algo="std3-td", sign=1.0), "per-sample"),
        (dict(algo="stddpg-zheng-actor-leads", critic_updates=10), "--simultaneous"),
        (dict(algo="td3", backup_actor="online"), "--backup-actor='online'"),
        (dict(algo="td3", follower="critic"), "--follower='critic'"),
        (dict(algo="td3", damping_decay=-1.0), "--damping-decay"),
        (dict(algo="sddpg-td", damping_decay=1e5), "needs --solver=cg"),
        (dict(algo="td3", damping_decay=1e5), "needs --solver=cg"),
        (
            dict(algo="stddpg-zheng-critic-leads", backup_actor="target"),
            "gradient in θ is 0",
        ),
    ],
)
def test_bad_combinations_are_refused_with_a_message_that_says_why(overrides, message):
    algo = overrides.pop("algo")
    with pytest.raises(ConfigError, match=message) as err:
        resolve(algo, "paper", **overrides)
    assert "\n" not in str(err.value)


def test_a_td_follower_without_correction_is_the_live_actor_ablation():
    # follower=td with curvature none is allowed (no correction: nothing to refuse) and is
    # exactly the td3-live preset's update.
    a = learner("td3-live", dtype="float32")
    b_ = learner("td3-live", dtype="float32", follower="td")
    state, bs = trained_state(a), batch(grad_steps=2)
    sa, _ = jax.jit(a._burst)(state, bs)
    sb, _ = jax.jit(b_._burst)(trained_state(b_), bs)
    np.testing.assert_array_equal(flat(sa), flat(sb))


def test_std3_td_s_actor_follows_q1_of_the_updated_critics_every_second_step():
    # Twin critics, policy delay 2: the third gradient step leaves the actor alone, the fourth
    # moves it by Adam on -D against Q1 of the critics after that step's update (Adam's second
    # step, which sees the direction's size, not only its sign); D against Q2 would differ.
    lrn = learner("std3-td", dtype="float32")
    assert lrn.n_critics == 2 and lrn.cfg.policy_delay == 2 and not lrn.cfg.simultaneous
    step = jax.jit(lrn._burst)
    state, _ = step(trained_state(lrn), batch(seed=3, grad_steps=2))
    third, metrics = step(jax.tree_util.tree_map(jnp.copy, state), batch(seed=4, grad_steps=1))
    assert float(metrics["actor_updated"][0]) == 0
    np.testing.assert_array_equal(flat(third.actor), flat(state.actor))
    bs = batch(seed=5, grad_steps=1)
    fourth, metrics = step(jax.tree_util.tree_map(jnp.copy, third), bs)
    assert float(metrics["actor_updated"][0]) == 1
    b = jax.tree_util.tree_map(lambda x: x[0, 0], bs)
    after, _ = jax.jit(lrn._critic_step)(third, b)
    td_direction = jax.jit(lrn.td_direction)
    moved = {}
    for k in (0, 1):
        w = jax.tree_util.tree_map(lambda x, k=k: x[k], after.critic)
        d = td_direction(third.actor, w, third.critic_target, b)[0]
        updates, _ = lrn.actor_tx.update(
            jax.tree_util.tree_map(jnp.negative, d), third.actor_opt, third.actor
        )
        moved[k] = flat(jax.tree_util.tree_map(jnp.add, third.actor, updates))
    np.testing.assert_allclose(flat(fourth.actor), moved[0], rtol=0, atol=1e-6)
    assert np.max(np.abs(flat(fourth.actor) - moved[1])) > 1e-5


def test_the_td_follower_presets_are_the_protocol_s_configuration():
    # The values the reproduction's protocol pre-registers for each preset (and Zheng et al.'s
    # code's, for theirs): a change to any of them changes what the committed runs mean.
    for algo, twin in [("sddpg-td", False), ("std3-td", True)]:
        cfg = resolve(algo, "paper")
        assert (cfg.follower, cfg.curvature, cfg.solver, cfg.damping) == (
            "td",
            "gauss-newton",
            "exact",
            1e-2,
        ), algo
        assert cfg.backup_actor == "live" and cfg.twin_critics == twin and not cfg.simultaneous
    for algo, follower in [
        ("stddpg-zheng-actor-leads", "td"),
        ("stddpg-zheng-critic-leads", "actor"),
    ]:
        cfg = resolve(algo, "paper")
        assert cfg.follower == follower and cfg.backup_actor == "live", algo
        assert (cfg.curvature, cfg.solver, cfg.cg_iters) == ("hessian", "cg", 10), algo
        assert (cfg.damping, cfg.damping_decay, cfg.simultaneous) == (0.0, 1e5, True), algo
        assert not cfg.twin_critics and cfg.target_noise == 0 and cfg.policy_delay == 1, algo
