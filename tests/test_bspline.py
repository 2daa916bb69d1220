"""``ccjax._eval.bspline``: the bicubic weights every regular patch and every grid-kernel
query use, against the Cox-de Boor recursion on uniform knots (written here, sharing nothing
with the closed forms under test) and against finite differences."""

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

from ccjax._eval.bspline import cubic_basis, num_derivatives, patch_weights  # noqa: E402


def cox_de_boor(t, k, p=3):
    """The uniform B-spline N_{k,p}(t) on knots ..., -1, 0, 1, ... shifted so that the four
    cubics non-zero on [0, 1] are k = 0..3 (N_k supported on [k - 3, k + 1])."""
    def n(i, q, x):
        if q == 0:
            return np.where((i <= x) & (x < i + 1), 1.0, 0.0)
        return ((x - i) * n(i, q - 1, x) + (i + q + 1 - x) * n(i + 1, q - 1, x)) / q
    return n(k - 3, p, t)


T = np.array([0.0, 1e-9, 0.125, 0.3, 0.5, 0.77, 0.999999])


def test_basis_matches_cox_de_boor():
    (b,) = cubic_basis(T, 0)
    ref = np.stack([cox_de_boor(T, k) for k in range(4)], -1)
    np.testing.assert_allclose(np.asarray(b), ref, rtol=0, atol=1e-15)
    assert np.allclose(np.asarray(b).sum(-1), 1.0, rtol=0, atol=1e-15)  # partition of unity


@pytest.mark.parametrize("order", [1, 2])
def test_basis_derivatives_match_finite_differences(order):
    h = 1e-6
    t = np.array([0.2, 0.5, 0.8])
    d = np.asarray(cubic_basis(t, order)[order])
    lo, hi = (np.asarray(cubic_basis(t + s, order)[order - 1]) for s in (-h, h))
    np.testing.assert_allclose(d, (hi - lo) / (2 * h), rtol=0, atol=1e-8)


def test_patch_weights_layout_and_polynomial_reproduction():
    """Row-major grid (index 4 (j + 1) + (i + 1), i along u): control points on a cubic
    f(x, y) = the cubic's B-spline coefficients reproduce f; here the linear and bilinear
    parts, for which the coefficients are f at the grid points themselves."""
    rng = np.random.default_rng(0)
    grid = np.array([(i, j) for j in range(-1, 3) for i in range(-1, 3)], np.float64)
    a, b, c, d = rng.normal(size=4)
    f = a + b * grid[:, 0] + c * grid[:, 1] + d * grid[:, 0] * grid[:, 1]
    for u, v in [(0.0, 0.0), (0.3, 0.9), (1.0, 0.5), (1.3, -0.2)]:  # outside: extrapolates
        w = np.asarray(patch_weights(u, v, 2))
        assert w.shape == (num_derivatives(2), 16)
        val, fu, fv, fuu, fuv, fvv = w @ f
        np.testing.assert_allclose([val, fu, fv, fuu, fuv, fvv],
                                   [a + b * u + c * v + d * u * v, b + d * v, c + d * u, 0, d, 0],
                                   rtol=0, atol=1e-13)
    for order in (0, 1):
        assert np.asarray(patch_weights(0.4, 0.6, order)).shape == (num_derivatives(order), 16)
