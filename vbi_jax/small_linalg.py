"""Small dense linear systems solved by unrolled elimination: a few fused elementwise operations.

The model's systems are tiny — a block's body DOFs on rigid ground (``vbi_jax.assembly``), its actuators
(the sliding-mode controller's equivalent control), the axles on the span (the beam's Woodbury
correction).  Traced into a rollout, ``jnp.linalg.solve`` is a LAPACK custom call with a pivot loop
around it: kernels of its own in the program, a slow lowering, and inside the time loop (the
sliding-mode controller's) a library call per control step (``docs/performance.md`` has the figures).
Written out, a 2 × 2 or 6 × 6 solve fuses with its neighbours.  Beyond :data:`SMALL_SOLVE_MAX` the
functions fall back to LAPACK.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

SMALL_SOLVE_MAX = 8
"""Systems up to this size are solved by unrolled elimination; larger ones by LAPACK (``jnp.linalg.solve``)."""


def small_solve(A, b):
    """Solve ``A x = b`` for a small (m, m) ``A`` whose leading minors are positive, ``b`` (m,).

    A symmetric positive definite matrix (a stiffness on rigid ground) is such a matrix, and so is
    ``N I + D ΦᵀΦ`` (D ≥ 0 diagonal), which is similar to one: elimination needs no pivoting.
    Gaussian elimination unrolled over the static size ``m``; Cramer's rule for m = 2.
    """
    m = A.shape[0]
    if m == 1:
        return b / A[0]
    if m == 2:
        return _cramer(A, b)
    for k in range(m - 1):
        f = A[k + 1:, k] / A[k, k]
        A = A.at[k + 1:, :].add(-f[:, None] * A[k:k + 1, :])
        b = b.at[k + 1:].add(-f * b[k])
    x = [None] * m
    for k in reversed(range(m)):
        acc = b[k]
        for j in range(k + 1, m):
            acc = acc - A[k, j] * x[j]
        x[k] = acc / A[k, k]
    return jnp.stack(x)


def _cramer(A, b):
    """``A⁻¹ b`` for a (2, 2) ``A`` by Cramer's rule: exact for any nonsingular ``A``."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det


def solve_positive(A, B):
    """``A⁻¹ B`` for an (m, m) ``A`` whose leading minors are positive (see :func:`small_solve`), ``B`` (m,)
    or (m, k) (column by column); by LAPACK beyond :data:`SMALL_SOLVE_MAX`."""
    if A.shape[0] > SMALL_SOLVE_MAX:
        return jnp.linalg.solve(A, B)
    if B.ndim == 1:
        return small_solve(A, B)
    return jnp.stack([small_solve(A, B[:, j]) for j in range(B.shape[1])], axis=1)


def solve_blocks(A, b):
    """``A_v⁻¹ b_v`` for a batch of nonsingular (V, m, m) ``A`` and (V, m) ``b``: without pivoting only
    where it needs none (m ≤ 2: a division, Cramer's rule), by LAPACK otherwise."""
    m = A.shape[-1]
    if m == 1:
        return b / A[:, 0]
    if m == 2:
        return jax.vmap(_cramer)(A, b)
    return jnp.linalg.solve(A, b[..., None])[..., 0]
