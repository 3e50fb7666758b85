"""Linear solvers for ``(K2 + damping I) x = b`` on flat vectors.

All share the shape of ``solve(..., b) -> x``: conjugate gradient takes a matrix-free
``matvec``; the block solver takes the diagonal blocks; the dense solver takes the matrix.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def conjugate_gradient(
    matvec: Callable[[jax.Array], jax.Array], b: jax.Array, iters: int
) -> tuple[jax.Array, jax.Array]:
    """``iters`` steps of conjugate gradient from ``x0 = 0`` (Hestenes-Stiefel).

    Returns ``(x, relative_residual)`` with ``relative_residual = |b - A x| / |b|`` taken from
    the CG recurrence. This is textbook CG also on an indefinite matrix (the Hessian of ``L``
    may be indefinite): a negative ``pᵀAp`` gives a negative step. Only an exactly zero
    ``pᵀAp`` (an exactly converged residual) is skipped instead of producing NaN.
    """
    zero = jnp.zeros_like(b)
    tiny = jnp.finfo(b.dtype).tiny

    def body(_, carry):
        x, r, p, rs = carry
        ap = matvec(p)
        pap = jnp.vdot(p, ap)
        ok = jnp.abs(pap) > tiny
        alpha = jnp.where(ok, rs / jnp.where(ok, pap, 1.0), 0.0)
        x = x + alpha * p
        r = r - alpha * ap
        rs_new = jnp.vdot(r, r)
        beta = jnp.where(rs > tiny, rs_new / jnp.where(rs > tiny, rs, 1.0), 0.0)
        p = r + beta * p
        return x, r, p, rs_new

    rs0 = jnp.vdot(b, b)
    x, r, _, _ = jax.lax.fori_loop(0, iters, body, (zero, b, b, rs0))
    b_norm = jnp.sqrt(rs0)
    rel = jnp.linalg.norm(r) / jnp.where(b_norm > 0, b_norm, 1.0)
    return x, rel


def dense_solve(matrix: jax.Array, b: jax.Array) -> jax.Array:
    """Dense solve of ``matrix @ x = b`` (``matrix`` already includes the damping)."""
    return jnp.linalg.solve(matrix, b)


def block_diagonal_solve(blocks: jax.Array, b_blocks: jax.Array) -> jax.Array:
    """Solve each ``blocks[k] @ x[k] = b_blocks[k]``; ``blocks`` is ``(n, o, o)``."""
    if blocks.shape[-1] == 1:
        return b_blocks / blocks[..., 0]
    return jnp.linalg.solve(blocks, b_blocks[..., None])[..., 0]


# Largest block the unrolled Cholesky handles; larger blocks go to the batched LAPACK solve,
# which on CPU costs ~20x more per small block (measured: 16384 4x4 blocks, 8.5 ms vs 0.36).
UNROLLED_CHOLESKY_MAX = 8


def spd_block_solve(blocks: jax.Array, b_blocks: jax.Array) -> jax.Array:
    """:func:`block_diagonal_solve` for symmetric positive definite blocks.

    Blocks of size <= ``UNROLLED_CHOLESKY_MAX`` are factored by a Cholesky written out entry by
    entry, vectorized over the blocks (elementwise work on ``n``-long arrays); a singular
    block gives inf/NaN, as the general solver does."""
    o = blocks.shape[-1]
    if o == 1 or o > UNROLLED_CHOLESKY_MAX:
        return block_diagonal_solve(blocks, b_blocks)
    low = [[None] * o for _ in range(o)]
    for j in range(o):
        low[j][j] = jnp.sqrt(blocks[:, j, j] - sum(low[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, o):
            dot = sum(low[i][k] * low[j][k] for k in range(j))
            low[i][j] = (blocks[:, i, j] - dot) / low[j][j]
    y = [None] * o
    for i in range(o):
        y[i] = (b_blocks[:, i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [None] * o
    for i in reversed(range(o)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, o))) / low[i][i]
    return jnp.stack(x, axis=-1)
