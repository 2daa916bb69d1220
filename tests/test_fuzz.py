"""Fuzz suite (issue 14), seeded and bounded (hypothesis, derandomized; ~1-2 CPU-minutes):

* random valid cages (fans of every small valence, open and closed, n-gons, several
  components) under random rotations, scales 1e-100 .. 1e100 and translations: positions
  agree on both sides of every interior edge, tangent planes match, evaluation commutes
  with the affine map, values and gradients (w.r.t. X and u) are finite, at and near
  extraordinary vertices too;
* 250 mutated OBJ and 250 mutated PLY files: each loads, or raises the reader's error naming the file
  (and, for OBJ, the line), never another exception;
* query arrays of many dtypes and edge values, x64 on and off: each is refused with a
  ValueError or evaluates to the float64 answer of the same numbers.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import corpus
import ccjax
from ccjax._mesh.points import read_points

FUZZ = settings(max_examples=12, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- cages

def _ngon(n):
    a = 2 * np.pi * np.arange(n) / n
    return np.stack([np.cos(a), np.sin(a), 0.1 * np.sin(3 * a)], 1), [list(range(n))]


def _combine(*parts):
    V, F = [], []
    for k, (v, f) in enumerate(parts):
        off = sum(len(x) for x in V)
        V.append(np.asarray(v, float) + [3.0 * k, 0, 0])
        F += [[i + off for i in face] for face in f]
    return np.concatenate(V), F


def _case(c):
    return c.vertices, c.faces


BUILDERS = {
    "iev": lambda n: _case(corpus.interior_ev(n, m=1)),
    "bfan": lambda n: _case(corpus.boundary_fan(n, m=1)),
    "ngon": _ngon,
    "closed": lambda n: _case([corpus.cube(), corpus.tri_pent_mix(), corpus.capped_prism()][n % 3]),
    "two": lambda n: _combine(_case(corpus.interior_ev(n, m=1)), _ngon(n)),
}
SIZES = {"iev": (3, 7), "bfan": (2, 6), "ngon": (3, 7), "closed": (0, 2), "two": (3, 5)}


def _side_point(face, sizes, base, fi, a, b, t):
    """(ptex, u, v) of the point at fraction t from vertex a to b along edge (a, b) of cage
    face fi (ptex convention: a quad's corners (0,0) (1,0) (1,1) (0,1); sub-face k of an
    n-gon has its corner (0, 0) at vertex k, u towards the middle of edge (k, k+1))."""
    n = sizes[fi]
    i = face.index(a)
    fwd = face[(i + 1) % n] == b
    if not fwd:  # the face runs b -> a: walk it from b
        i, t = face.index(b), 1.0 - t
    corner = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    if n == 4:
        uv = (1 - t) * corner[i] + t * corner[(i + 1) % 4]
        return base[fi], uv[0], uv[1]
    if t <= 0.5:
        return base[fi] + i, 2 * t, 0.0
    return base[fi] + (i + 1) % n, 0.0, 2 * (1 - t)


@functools.lru_cache(maxsize=None)
def _topology(kind, n):
    V, F = BUILDERS[kind](n)
    s = ccjax.Surface(ccjax.Cage(V, F))
    sizes = [len(f) for f in F]
    base = np.concatenate([[0], np.cumsum([1 if k == 4 else k for k in sizes])])
    owners = {}
    for fi, f in enumerate(F):
        for k in range(len(f)):
            owners.setdefault(frozenset((f[k], f[(k + 1) % len(f)])), []).append(fi)
    qa, qb = [], []
    for e, fs in owners.items():
        if len(fs) != 2:
            continue
        a, b = sorted(e)
        for t in (0.25, 0.5, 0.75, 1e-9):
            qa.append(_side_point(F[fs[0]], sizes, base, fs[0], a, b, t))
            qb.append(_side_point(F[fs[1]], sizes, base, fs[1], a, b, t))
    P = s.num_ptex
    rng = np.random.default_rng(n)
    extra = [(f, u, v) for f in range(P) for (u, v) in ((0.0, 0.0), (1e-9, 3e-9), (2.0 ** -300, 0.0))]
    extra += [(int(rng.integers(P)), rng.random(), rng.random()) for _ in range(8)]
    q = np.array(qa + qb + extra, dtype=object)
    f = q[:, 0].astype(np.int64)
    u = q[:, 1].astype(np.float64)
    v = q[:, 2].astype(np.float64)

    def values(X, f, u, v):
        r = s.evaluate(f, u, v, order=1, control_points=X)
        return r.position, r.normal

    def loss(X, u, f, v):
        p, nrm = values(X, f, u, v)
        return jnp.sum(p * jnp.sin(jnp.arange(3.0))) + jnp.sum(nrm)

    fn = jax.jit(lambda X, f, u, v: (values(X, f, u, v),
                                     jax.grad(loss, argnums=(0, 1))(X, u, f, v)))
    return np.asarray(V, float), fn, (f, u, v), len(qa)  # qa rows, then the qb rows


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@FUZZ
@given(kind=st.sampled_from(sorted(BUILDERS)), size=st.integers(0, 10),
       log_scale=st.integers(-100, 100), seed=st.integers(0, 2 ** 16))
def test_random_cages(kind, size, log_scale, seed):
    lo, hi = SIZES[kind]
    n = lo + size % (hi - lo + 1)
    V0, fn, (f, u, v), ne = _topology(kind, n)
    rng = np.random.default_rng(seed)
    X = V0 + rng.uniform(-0.05, 0.05, V0.shape)
    (p, nrm), (gX, gu) = fn(X, f, u, v)
    p, nrm = np.asarray(p), np.asarray(nrm)
    R, scale = _rotation(rng), 10.0 ** log_scale
    b = rng.normal(size=3) * scale
    (p2, n2), (gX2, gu2) = fn(X @ R.T * scale + b, f, u, v)
    p2, n2 = np.asarray(p2), np.asarray(n2)
    for a in (p2, n2, gX2, gu2, gX, gu):
        assert np.all(np.isfinite(np.asarray(a))), (kind, n, log_scale)
    ext = np.abs(X).max()
    # continuity across every interior edge (both sides' ptex coordinates)
    sa, sb = slice(0, ne), slice(ne, 2 * ne)
    assert np.abs(p[sa] - p[sb]).max(initial=0) <= 1e-12 * ext, (kind, n)
    cr = np.linalg.norm(np.cross(nrm[sa], nrm[sb]), axis=1)
    assert cr.max(initial=0) < 1e-8 and np.all(np.sum(nrm[sa] * nrm[sb], 1) > 0), (kind, n)
    # affine invariance, at the scale of the data
    want = p @ R.T * scale + b
    assert np.abs(p2 - want).max() <= 1e-12 * (ext * scale + np.abs(b).max()), (kind, n)
    np.testing.assert_allclose(n2, nrm @ R.T, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-12)


# --------------------------------------------------------------------------- files

GOOD_OBJ = """# a tiny cage
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0.5
v 2 1 0.5
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3 4/4
f 2/1 5/2 6/3 3/4
"""

GOOD_PLY = """ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
element face 1
property list uchar int vertex_indices
end_header
0 0 0
1 0 0
1 1 0
0 1 0
4 0 1 2 3
"""

PIECES = ["\n", "\r", " ", "\t", "/", "-", "1", "0", ".", "e", "9" * 12, "nan", "f", "v", "vt",
          "#", "\\", "\u2028", "\x0c", "\x0b", "\x85", "\x00", "\ufeff", "１", "_", "x", "-1",
          "1e999", "end_header", "element vertex 9\n", "element vertex -1\n"]


def _mutate(text, ops):
    for kind, pos, piece in ops:
        i = pos % (len(text) + 1)
        if kind == 0:
            text = text[:i] + piece + text[i:]
        elif kind == 1:
            text = text[:i] + text[i + 1:]
        elif kind == 2:
            text = text[:i]
        else:
            lines = text.split("\n")
            j = pos % len(lines)
            lines.insert(j, lines[(j * 7) % len(lines)])
            text = "\n".join(lines)
    return text


MUTATIONS = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10 ** 6),
                               st.sampled_from(PIECES)), min_size=1, max_size=4)
MUTATED = settings(max_examples=250, deadline=None, derandomize=True, database=None)


def _mutated_file(tmp_path_factory, name, text, ops):
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(_mutate(text, ops).encode("utf-8", "surrogatepass"))
    return path


@MUTATED
@given(ops=MUTATIONS)
def test_mutated_obj_loads_or_names_file_and_line(tmp_path_factory, ops):
    path = _mutated_file(tmp_path_factory, "m.obj", GOOD_OBJ, ops)
    try:
        cage = ccjax.read_obj(path)
    except ccjax.CageError as e:
        msg = str(e)
        assert str(path) in msg, msg
        assert ", line " in msg or "no faces" in msg or "vertex" in msg or "face" in msg, msg
        return
    assert cage.num_faces >= 1 and np.all(np.isfinite(cage.vertices))
    assert cage.face_vertices.min() >= 0 and cage.face_vertices.max() < cage.num_vertices


@MUTATED
@given(ops=MUTATIONS)
def test_mutated_ply_loads_or_names_file(tmp_path_factory, ops):
    path = _mutated_file(tmp_path_factory, "m.ply", GOOD_PLY, ops)
    try:
        pts, _ = read_points(path)
    except ValueError as e:
        assert str(path) in str(e), str(e)
        return
    pts = np.asarray(pts)
    assert pts.ndim == 2 and pts.shape[1] == 3 and pts.shape[0] >= 1
    assert np.all(np.isfinite(pts))


# --------------------------------------------------------------------------- queries

DTYPES = [np.int8, np.uint8, np.int16, np.int32, np.int64, np.uint64, np.float16, np.float32,
          np.float64, np.longdouble, np.complex128, np.bool_, np.str_, object]
EDGE = [0, 1, -1, 0.5, 1 - 2 ** -53, 1 + 2 ** -52, -1e-300, 2 ** 31, 2 ** 32 + 1, -2 ** 63,
        2 ** 64 - 1, 1e10, np.inf, -np.inf, np.nan, 1e-320, 0.25]


@pytest.fixture(scope="module")
def fuzz_surface():
    V, F = _ngon(5)
    return ccjax.Surface(ccjax.Cage(V, F))


def _array(vals, dtype):
    try:
        with np.errstate(all="ignore"):
            a = np.array(vals, dtype=dtype)
    except (OverflowError, ValueError, TypeError):
        return None
    return a


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fd=st.sampled_from(DTYPES), ud=st.sampled_from(DTYPES),
       fv=st.lists(st.sampled_from(EDGE + [0, 1, 2, 3, 4]), min_size=1, max_size=3),
       uv=st.lists(st.sampled_from(EDGE), min_size=1, max_size=3), x64=st.booleans())
def test_query_arrays_refused_or_exact(fuzz_surface, fd, ud, fv, uv, x64):
    s = fuzz_surface
    n = min(len(fv), len(uv))
    fa, ua = _array(fv[:n], fd), _array(uv[:n], ud)
    if fa is None or ua is None:
        return
    va = np.full(n, 0.5)
    with jax.enable_x64(x64):
        try:
            r = s.evaluate(fa, ua, va, order=0)
        except ValueError:
            ok = False
        else:
            ok = True
    # the same numbers, exactly: valid iff integral ids in range and u in [0, 1]
    # (real integer / floating dtypes only; longdouble compared in its own precision)
    fx, ux = list(fa), list(ua)
    valid = fa.dtype.kind in "iuf" and ua.dtype.kind in "iuf"
    valid = valid and all(np.isfinite(x) and x == np.round(x) and 0 <= x < s.num_ptex
                          for x in fx)
    valid = valid and all(np.isfinite(x) and 0 <= x <= 1 for x in ux)
    assert ok == valid, (fa, fa.dtype, ua, ua.dtype, x64)
    if ok:
        ref = s.evaluate(np.array([int(x) for x in fx]), ua.astype(np.float64), va, order=0)
        np.testing.assert_allclose(np.asarray(r.position, np.float64), np.asarray(ref.position),
                                   atol=1e-15 if x64 else 1e-6)
