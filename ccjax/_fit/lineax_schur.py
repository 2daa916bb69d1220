"""A lineax solver that eliminates per-point blocks (Schur complement) for optimistix.

optimistix's ``LevenbergMarquardt`` hands its linear solver the least-squares
problem  min |A d - b|^2  with A = [J; sqrt(lambda) I] (``_Damped`` in
optimistix), for unknowns y = (X, U): global parameters X and per-point
parameters U (M, k). When every point residual r_i (the first leaf of the
residual, (M, c)) depends on U only through U[i], and the other residual
leaves not at all (true of the fitting problem: limit point at (u_i, v_i)
minus p_i; a regulariser of X), the normal equations have a block-diagonal
U part and U can be eliminated exactly, as bundle adjusters do:

* probing A with (0, e_j) for every coordinate j of U (k products) gives
  every point's blocks at once: B_i (c x k, rows of r_i) and D_i (k x k, the
  damping rows); H_i = B_i^T B_i + D_i^T D_i;
* the reduced system for X is S dX = [A^T b']_X with
  S z = [A^T w']_X, w = A (z, 0) with its point rows r_i replaced by
  (I - B_i H_i^-1 B_i^T) r_i, and b' = b - A (0, H^-1 [A^T b]_U);
  S is symmetric positive definite for lambda > 0 and is solved by
  ``lineax.CG`` (matrix-free: one product with A and one with A^T per step);
* then dU_i = H_i^-1 ([A^T b]_U - B_i^T (A (dX, 0))_r)_i.

Compared with ``lineax.LSMR`` on the whole system, the iterative part only
sees the 3V control-point unknowns, not the 2M correspondences.

``TruncatedLSMR``: ``lineax.LSMR`` whose stops at its step cap or its condition-number
limit count as a success, as a capped CG does in ``SchurComplement``. optimistix ends the
whole solve on any other result, although such an iterate still lowers the damped
least-squares objective (LSMR's residual norm falls monotonically).
"""

from typing import Any

import jax
import jax.numpy as jnp
import lineax as lx


def _split(y):
    X, U = y
    return X, U


class SchurComplement(lx.AbstractLinearSolver):
    """Least-squares solve of optimistix's damped LM system with y = (X, U), U (M, k)
    per-point parameters, residual (r (M, c), other) where r_i depends only on U[i] and
    ``other`` not on U. ``rtol``, ``atol``, ``max_steps``: of the inner ``lineax.CG``, which
    solves for the right-hand side scaled to max |b| = 1 (so ``atol`` is relative to it); a
    CG stopped by ``max_steps`` returns its truncated step as a success."""

    rtol: float = 1e-10
    atol: float = 1e-14
    max_steps: int = 10000

    def init(self, operator, options: dict[str, Any]):
        A = lx.linearise(operator)
        X0, U0 = _split(A.in_structure())
        M, k = U0.shape
        zX = jnp.zeros(X0.shape, X0.dtype)
        B, Dm = [], []
        for j in range(k):
            e = jnp.zeros((M, k), U0.dtype).at[:, j].set(1.0)
            (r, _), (_, dU) = A.mv((zX, e))
            B.append(r)
            Dm.append(dU)
        B = jnp.stack(B, -1)  # (M, c, k)
        Dm = jnp.stack(Dm, -1)  # (M, k, k)
        H = jnp.einsum("mci,mcj->mij", B, B) + jnp.einsum("mci,mcj->mij", Dm, Dm)
        Hinv = jnp.linalg.inv(H)
        return A, B, Hinv

    def compute(self, state, vector, options: dict[str, Any]):
        A, B, Hinv = state
        AT = A.transpose()
        X0, U0 = _split(A.in_structure())
        zX = jnp.zeros(X0.shape, X0.dtype)
        zU = jnp.zeros(U0.shape, U0.dtype)

        def project(w):  # point rows r_i -> (I - B_i H_i^-1 B_i^T) r_i
            (r, other), damped = w
            g = jnp.einsum("mci,mc->mi", B, r)
            r = r - jnp.einsum("mci,mij,mj->mc", B, Hinv, g)
            return (r, other), damped

        def S(z):
            return _split(AT.mv(project(A.mv((z, zU)))))[0]

        c = _split(AT.mv(vector))[1]  # [A^T b]_U
        q = jnp.einsum("mij,mj->mi", Hinv, c)
        Aq = A.mv((zX, q))
        b2 = jax.tree_util.tree_map(lambda a, b: a - b, vector, Aq)
        rhs = _split(AT.mv(b2))[0]
        op = lx.FunctionLinearOperator(S, jax.ShapeDtypeStruct(X0.shape, X0.dtype),
                                       tags=lx.positive_semidefinite_tag)
        # CG's tolerances hold per entry, atol absolute: solve for rhs / max|rhs|, so that
        # atol is relative to the right-hand side however small the gradient has become
        big = jnp.max(jnp.abs(rhs))
        big = jnp.where(big > 0, big, 1.0)
        sol = lx.linear_solve(op, rhs / big, lx.CG(rtol=self.rtol, atol=self.atol,
                                                   max_steps=self.max_steps), throw=False)
        dX = sol.value * big
        (rX, _), _ = A.mv((dX, zU))
        dU = jnp.einsum("mij,mj->mi", Hinv, c - jnp.einsum("mci,mc->mi", B, rX))
        # CG stopped by max_steps still gives a descent step (truncated CG): the LM's trust
        # region judges it, as it judges every step (lineax turns a non-finite solution into
        # a failure, ``singular``, after this)
        return (dX, dU), _truncated_ok(sol.result), dict(sol.stats)

    def transpose(self, state, options: dict[str, Any]):
        raise NotImplementedError("SchurComplement solves least-squares problems only forwards")

    def conj(self, state, options: dict[str, Any]):
        return state, options  # real problems only

    def assume_full_rank(self) -> bool:
        return False


def _truncated_ok(result):
    """A step cap or condition-number stop counts as a success (the iterate is a descent
    step; the LM's trust region judges it like any other)."""
    ok = ((result == lx.RESULTS.successful) | (result == lx.RESULTS.max_steps_reached)
          | (result == lx.RESULTS.conlim))
    return lx.RESULTS.where(ok, lx.RESULTS.successful, result)


class TruncatedLSMR(lx.AbstractLinearSolver):
    """``lineax.LSMR(rtol, atol, max_steps)``, with a solve stopped by ``max_steps`` or by
    LSMR's condition-number limit reported as successful (``_truncated_ok``)."""

    rtol: float
    atol: float
    max_steps: int

    def _inner(self):
        return lx.LSMR(rtol=self.rtol, atol=self.atol, max_steps=self.max_steps)

    def init(self, operator, options: dict[str, Any]):
        return self._inner().init(operator, options)

    def compute(self, state, vector, options: dict[str, Any]):
        x, result, stats = self._inner().compute(state, vector, options)
        return x, _truncated_ok(result), stats

    def transpose(self, state, options: dict[str, Any]):
        return self._inner().transpose(state, options)

    def conj(self, state, options: dict[str, Any]):
        return self._inner().conj(state, options)

    def assume_full_rank(self) -> bool:
        return self._inner().assume_full_rank()
