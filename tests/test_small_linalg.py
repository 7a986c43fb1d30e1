"""The unrolled small solves (`vbi_jax.small_linalg`) against LAPACK (numpy's), their derivatives against
central finite differences, and no LAPACK call left in the paper case's rollouts (the SMC's published
figures, which its equivalent control sets, are `test_paper_case`'s and `test_results_current`'s)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax.small_linalg import SMALL_SOLVE_MAX, small_solve, solve_blocks, solve_positive


def spd(rng, m):
    """A symmetric positive definite (m, m) matrix with a spread of stiffnesses (like a vehicle's K)."""
    a = rng.standard_normal((m, m)) * np.logspace(0, 3, m)[None, :]
    return a @ a.T + m * np.eye(m)


@pytest.mark.parametrize("m", range(1, SMALL_SOLVE_MAX + 3))
def test_positive_solves_match_lapack(m):
    # float64 solves of matrices of condition 3e5–3e6 (1 for m = 1): LAPACK's pivoted LU and the unrolled
    # elimination (no pivoting: none is needed for SPD) each err by about cond(A)·ε relative, so they agree
    # within 1e-13·cond(A), about 450 times that.
    rng = np.random.default_rng(m)
    A, b, B = spd(rng, m), rng.standard_normal(m), rng.standard_normal((m, 3))
    tol = 1e-13 * np.linalg.cond(A)
    np.testing.assert_allclose(solve_positive(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b),
                               rtol=tol, atol=tol * np.max(np.abs(np.linalg.solve(A, b))))
    ref = np.linalg.solve(A, B)
    np.testing.assert_allclose(solve_positive(jnp.asarray(A), jnp.asarray(B)), ref, rtol=tol,
                               atol=tol * np.max(np.abs(ref)))


def test_the_woodbury_matrix_form_needs_no_pivoting():
    # N I + D ΦᵀΦ with D ≥ 0: not symmetric, its leading minors positive (the docstring's claim)
    rng = np.random.default_rng(7)
    phi = rng.standard_normal((5, 4))
    A = 3.0 * np.eye(4) + np.diag([0.0, 2.0, 5.0, 1.0]) @ phi.T @ phi
    b = rng.standard_normal(4)
    np.testing.assert_allclose(small_solve(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b), rtol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_block_solves_match_lapack_for_any_nonsingular_matrix(m):
    # Cramer's rule is exact for any nonsingular 2 × 2 matrix, a zero on the diagonal included (where
    # elimination without pivoting would divide by zero); m = 3 is LAPACK's.
    rng = np.random.default_rng(10 + m)
    A = rng.standard_normal((4, m, m))
    A[0] = np.eye(m)[::-1] * 2.0  # a permutation: zero diagonal
    b = rng.standard_normal((4, m))
    ref = np.linalg.solve(A, b[..., None])[..., 0]
    np.testing.assert_allclose(solve_blocks(jnp.asarray(A), jnp.asarray(b)), ref, rtol=1e-12, atol=1e-12)


def test_solve_derivatives_match_central_differences():
    rng = np.random.default_rng(3)
    A0, b0, dA, db = spd(rng, 4), rng.standard_normal(4), rng.standard_normal((4, 4)), rng.standard_normal(4)
    for f in (lambda s: solve_positive(jnp.asarray(A0) + s * dA, jnp.asarray(b0) + s * db),
              lambda s: solve_blocks((jnp.asarray(A0[:2, :2]) + s * dA[:2, :2])[None], (b0[:2] + s * db[:2])[None])):
        _, tangent = jax.jvp(f, (0.0,), (1.0,))
        # h = 1e-4: the solve's rounding (cond(A) ε ≈ 1e-11 here) over 2h is 1e-7 of the tangent, the
        # truncation O(h²) smaller still
        h = 1e-4
        fd = (np.asarray(f(h)) - np.asarray(f(-h))) / (2 * h)
        np.testing.assert_allclose(tangent, fd, rtol=1e-6, atol=1e-9 * np.max(np.abs(fd)))


def test_no_lapack_call_is_left_in_the_paper_cases_rollout():
    # The static axle loads (a 2 × 2 stiffness) and the SMC's equivalent control (2 actuators) were the
    # rollout's LAPACK calls: the second ran in the time loop, once per control step.
    for controller in (vj.paper_pid(), vj.paper_smc()):
        c = vj.plan(vj.paper_bogie(), vj.paper_bridge(), controller, speed=300 / 3.6, run=vj.Run(duration=0.05))
        text = vj.rollout.lower(c, vj.History(), vj.Executor()).as_text()
        assert "lapack" not in text.lower() and "custom_call" not in text

