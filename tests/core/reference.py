"""Brute-force dense reference of the Stackelberg direction (docs/method.md §2), for tests only.

Flattens θ and w, builds K1 and K2 as explicit matrices with ``jax.jacobian`` /
``jax.hessian``, masks K2 to its block diagonal where asked, and solves densely (or runs
textbook CG in NumPy on the dense matrix).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree


def block_mask(tree, block_size: int) -> np.ndarray:
    """Boolean |w| x |w| mask: True where two entries share a block inside one array."""
    ids = []
    for k, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
        ids.append(k * 10**9 + np.arange(leaf.size) // block_size)
    ids = np.concatenate(ids)
    return ids[:, None] == ids[None, :]


def numpy_cg(a: np.ndarray, b: np.ndarray, iters: int) -> np.ndarray:
    x = np.zeros_like(b)
    r = b.copy()
    p = r.copy()
    rs = r @ r
    for _ in range(iters):
        ap = a @ p
        alpha = rs / (p @ ap)
        x = x + alpha * p
        r = r - alpha * ap
        rs_new = r @ r
        p = r + rs_new / rs * p
        rs = rs_new
    return x


def dense_matrices(q_fn, pi_fn, theta, w, obs, targets, curvature, estimator):
    _, ut = ravel_pytree(theta)
    mats = jax.jit(_dense_matrices, static_argnums=(0, 1, 6, 7))(
        q_fn, pi_fn, theta, w, obs, targets, curvature, estimator
    )
    return [np.asarray(a) for a in mats], ut


def _dense_matrices(q_fn, pi_fn, theta, w, obs, targets, curvature, estimator):
    tf, ut = ravel_pytree(theta)
    wf, uw = ravel_pytree(w)

    def qv(t, w_):
        return q_fn(uw(w_), obs, pi_fn(ut(t), obs))

    def objective_j(t, w_):
        return jnp.mean(qv(t, w_))

    def loss_l(t, w_):
        return jnp.mean((qv(t, w_) - targets) ** 2)

    gt, gw = jax.grad(objective_j, argnums=(0, 1))(tf, wf)
    batch = obs.shape[0]
    if curvature == "hessian":
        k1 = jax.jacobian(jax.grad(loss_l, argnums=1), argnums=0)(tf, wf).T
        k2 = jax.hessian(loss_l, argnums=1)(tf, wf)
    elif estimator == "per-sample":
        g = jax.jacobian(qv, argnums=1)(tf, wf)
        h = jax.jacobian(qv, argnums=0)(tf, wf)
        k1 = 2.0 / batch * h.T @ g
        k2 = 2.0 / batch * g.T @ g
    else:
        k1 = 2.0 * jnp.outer(gt, gw)
        k2 = 2.0 * jnp.outer(gw, gw)
    return gt, gw, k1, k2


def reference_direction(
    q_fn,
    pi_fn,
    theta,
    w,
    obs,
    targets,
    *,
    curvature="gauss-newton",
    solver="block",
    block_size=1,
    cg_iters=5,
    damping=1e-5,
    estimator="per-sample",
    sign=-1.0,
):
    (gt, gw, k1, k2), ut = dense_matrices(q_fn, pi_fn, theta, w, obs, targets, curvature, estimator)
    if curvature == "none":
        return ut(jnp.asarray(gt))
    if solver == "block":
        k2 = k2 * block_mask(w, block_size)
    a = k2 + damping * np.eye(k2.shape[0])
    x = numpy_cg(a, gw, cg_iters) if solver == "cg" else np.linalg.solve(a, gw)
    return ut(jnp.asarray(gt + sign * k1 @ x))


def listing_transcription(q_fn, pi_fn, theta, w, obs):
    """Appendix I's ``calculate_s_actor_loss``, line by line in NumPy; returns the ascent D.

    The listing sets ``para.grad`` and lets the (minimizing) optimizer step, so the ascent
    direction is minus what it writes into ``.grad``.
    """
    tf, ut = ravel_pytree(theta)
    wf, uw = ravel_pytree(w)

    def q(t, w_):  # q = -ac.q(states, actions_pred).mean()
        return -jnp.mean(q_fn(uw(w_), obs, pi_fn(ut(t), obs)))

    dq_dtheta, dq_dw = jax.grad(q, argnums=(0, 1))(tf, wf)
    dq_dw_vec = np.asarray(dq_dw)[None, :]
    dq_dtheta_vec = np.asarray(dq_dtheta)[None, :]
    k_1 = 2 * np.transpose(dq_dw_vec) @ dq_dtheta_vec
    k_2_dia = 2 * dq_dw_vec * dq_dw_vec
    rec_k_2_dia = np.reciprocal(k_2_dia + 1e-5)
    dq_dtheta_stack = np.transpose(dq_dtheta_vec) + np.transpose(k_1) * rec_k_2_dia @ np.transpose(
        dq_dw_vec
    )
    para_grad = dq_dtheta_stack[:, 0]
    return ut(jnp.asarray(-para_grad))


def dense_leader_matrices(
    objective_fn, loss_fn, leader, follower, curvature="hessian", residual_fn=None
):
    """``∇xJ``, ``∇yJ``, ``K1`` (|x| x |y|), ``K2`` (|y| x |y|) as explicit float matrices.

    ``curvature="hessian"``: the second derivatives of ``loss_fn(x, y)``; ``"gauss-newton"``:
    ``K1 = (2/B) Rxᵀ Ry``, ``K2 = (2/B) Ryᵀ Ry`` from the full Jacobians of ``residual_fn``.
    Jitted (one compile instead of op-by-op dispatch; the functions are static)."""
    _, ux = ravel_pytree(leader)
    mats = jax.jit(_dense_leader_matrices, static_argnums=(0, 1, 4, 5))(
        objective_fn, loss_fn, leader, follower, curvature, residual_fn
    )
    return [np.asarray(m) for m in mats], ux


def _dense_leader_matrices(objective_fn, loss_fn, leader, follower, curvature, residual_fn):
    xf, ux = ravel_pytree(leader)
    yf, uy = ravel_pytree(follower)

    def obj(a, b):
        return objective_fn(ux(a), uy(b))

    gx, gy = jax.grad(obj, argnums=(0, 1))(xf, yf)
    if curvature == "hessian":

        def loss(a, b):
            return loss_fn(ux(a), uy(b))

        k1 = jax.jacobian(jax.grad(loss, argnums=1), argnums=0)(xf, yf).T
        k2 = jax.hessian(loss, argnums=1)(xf, yf)
    else:

        def res(a, b):
            return residual_fn(ux(a), uy(b))

        rx = jax.jacobian(res, argnums=0)(xf, yf)
        ry = jax.jacobian(res, argnums=1)(xf, yf)
        s = 2.0 / rx.shape[0]
        k1, k2 = s * rx.T @ ry, s * ry.T @ ry
    return gx, gy, k1, k2


_LEADER_MATS: dict = {}  # (functions, id of the point, curvature) -> (θ, w, matrices)


def reference_leader_direction(
    objective_fn,
    residual_fn,
    theta,
    w,
    *,
    curvature="gauss-newton",
    solver="exact",
    block_size=1,
    cg_iters=5,
    damping=1e-5,
    loss_fn=None,
):
    """``D = ∇θJ - K1 (K2 + λI)^-1 ∇wJ`` from dense matrices; the follower loss is
    ``mean r²`` unless ``loss_fn`` is given (then Hessian curvature only)."""
    curvature_of_mats = "hessian" if curvature == "none" else curvature
    # The matrices depend on the functions, the point and the curvature only: a test that
    # checks several solvers or dampings on one problem forms (and compiles) them once.
    key = (objective_fn, residual_fn, loss_fn, id(theta), id(w), curvature_of_mats)
    hit = _LEADER_MATS.get(key)
    if hit is not None and hit[0] is theta and hit[1] is w:
        (gt, gw, k1, k2), ut = hit[2]
    else:
        mse = loss_fn
        if mse is None:

            def mse(t, w_):
                return jnp.mean(residual_fn(t, w_) ** 2)

        mats = dense_leader_matrices(objective_fn, mse, theta, w, curvature_of_mats, residual_fn)
        if len(_LEADER_MATS) >= 64:
            _LEADER_MATS.pop(next(iter(_LEADER_MATS)))
        _LEADER_MATS[key] = (theta, w, mats)
        (gt, gw, k1, k2), ut = mats
    if curvature == "none":
        return ut(jnp.asarray(gt))
    if solver == "block":
        k2 = k2 * block_mask(w, block_size)
    a = k2 + damping * np.eye(k2.shape[0])
    x = numpy_cg(a, gw, cg_iters) if solver == "cg" else np.linalg.solve(a, gw)
    return ut(jnp.asarray(gt - k1 @ x))
