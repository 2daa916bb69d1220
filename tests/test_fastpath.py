"""The prototype fast path (ccjax/_fastpath.py) gives Surface.evaluate's numbers to round-off."""

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

import ccjax  # noqa: E402
from ccjax._cli import builtin_cage  # noqa: E402
from ccjax._fastpath import FastEvaluator  # noqa: E402




@pytest.fixture(scope="module")
def spot():
    s = ccjax.Surface(ccjax.read_obj(builtin_cage("spot")))
    return s, FastEvaluator(s, levels=6)


def _queries(s, rng, n):
    face = rng.integers(0, s.num_ptex, n).astype(np.int32)
    u, v = rng.random(n), rng.random(n)
    # points near the corners (extraordinary vertices and n-gon centres), deeper than the
    # fast path's levels: these go through the exact kernel
    m = n // 3
    r = 10.0 ** rng.uniform(-9, -1, m)
    u[:m] = r * rng.random(m)
    v[:m] = r * rng.random(m)
    u[m:m + 4] = 0.0
    v[m:m + 4] = 0.0
    v[m + 4:m + 8] = 1.0
    u[m + 4:m + 8] = 1.0
    return face, u, v


def test_fast_path_matches_evaluate(spot):
    s, fe = spot
    order = 2  # positions, first and second derivatives, normals: one compilation
    rng = np.random.default_rng(order)
    face, u, v = _queries(s, rng, 1000)
    a = s.evaluate(face, u, v, order=order)
    b = fe.evaluate(face, u, v, order=order)
    for name in ("position", "du", "dv", "duu", "duv", "dvv"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None:
            assert y is None
            continue
        x, y = np.asarray(x), np.asarray(y)
        scale = np.maximum(np.abs(x).max(axis=1, keepdims=True), 1.0)
        assert np.all(np.abs(x - y) <= 1e-12 * scale), name
    if order >= 1:
        assert np.allclose(np.asarray(a.normal), np.asarray(b.normal), atol=1e-9)


def test_fast_path_float32_and_new_points(spot):
    s, fe = spot
    rng = np.random.default_rng(7)
    face, u, v = _queries(s, rng, 1000)
    X = np.asarray(s.cage.vertices) + 0.01 * rng.standard_normal((s.num_vertices, 3))
    a = s.evaluate(face, u, v, order=2, control_points=X)
    b = fe.evaluate(face, u, v, order=2, control_points=X)
    assert np.abs(np.asarray(a.du) - np.asarray(b.du)).max() < 1e-12
    X32 = X.astype(np.float32)
    a = s.evaluate(face, u.astype(np.float32), v.astype(np.float32), order=0, control_points=X32)
    b = fe.evaluate(face, u.astype(np.float32), v.astype(np.float32), order=0, control_points=X32)
    assert b.position.dtype == np.float32
    assert np.abs(np.asarray(a.position) - np.asarray(b.position)).max() < 1e-5
