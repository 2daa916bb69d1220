"""The ``edge_and_corner`` boundary rule evaluated exactly (issue 16): boundary vertices of
one face are sharp corners; against OpenSubdiv's limit surface (stored references,
tests/osd_edge_corner_reference.py)."""

from pathlib import Path

import numpy as np
import pytest

import ccjax
from ccjax import Cage, Surface

DATA = Path(__file__).resolve().parent / "data" / "osd_edge_corner"
NAMES = sorted(p.stem for p in DATA.glob("*.npz"))


def _case(name):
    z = np.load(DATA / f"{name}.npz")
    cage = Cage.from_flat(z["vertices"], z["face_vertices"], z["face_offsets"])
    return cage, z


@pytest.mark.parametrize("name", NAMES)
def test_edge_and_corner_matches_opensubdiv(name):
    """Positions to round-off of the bounding box and first derivatives to round-off of
    their size; the edge-only surface (the default) is far from it, so the test can fail."""
    assert len(NAMES) == 4
    cage, z = _case(name)
    s = Surface(cage.with_tags(boundary="edge_and_corner"))
    ev = s.evaluate(z["face"], z["u"], z["v"], order=1)
    diag = np.linalg.norm(np.ptp(cage.vertices, axis=0))
    assert np.abs(np.asarray(ev.position) - z["position"]).max() <= 1e-14 * diag
    for d in ("du", "dv"):
        ref = z[d]
        assert np.abs(np.asarray(getattr(ev, d)) - ref).max() <= 1e-13 * np.abs(ref).max(), d
    smooth = Surface(cage).evaluate(z["face"], z["u"], z["v"], order=0).position
    assert np.abs(np.asarray(smooth) - z["position"]).max() > 1e-3 * diag


def test_sharp_corners_are_interpolated_and_smooth_elsewhere():
    """At every sharp corner the limit is the cage vertex itself, with the tangent plane of
    its two boundary edges; queries close to the corners and to the extraordinary vertices
    next to them are finite and continuous across the patches (the corner faces next to
    an extraordinary vertex are refined into B-spline patches)."""
    cage, _ = _case("holey_grid")
    s = Surface(cage.with_tags(boundary="edge_and_corner"))
    topo = s.topology
    corner = np.flatnonzero(topo.vertex_boundary & (topo.vertex_valence == 2))
    assert corner.size >= 4
    fo = np.asarray(topo.face_offsets)
    fv = np.asarray(topo.face_vertices)
    ptex = []
    uv = []
    for c in corner:
        k = int(np.flatnonzero(fv == c)[0])
        f = int(np.searchsorted(fo, k, side="right") - 1)
        ptex.append(f)    # holey_grid is all quads: ptex face = face
        uv.append([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)][k - fo[f]])
    uv = np.array(uv)
    ev = s.evaluate(ptex, uv[:, 0], uv[:, 1], order=1)
    np.testing.assert_allclose(np.asarray(ev.position), cage.vertices[corner], rtol=0,
                               atol=1e-15)
    n = np.cross(np.asarray(ev.du), np.asarray(ev.dv))
    assert np.all(np.linalg.norm(n, axis=1) > 1e-6)
    # the plan: every corner face is a REGULAR (bicubic) leaf, refined where an EV is near
    from ccjax._patches import REGULAR

    plan = s.plan
    G = plan.lookup.shape[1]
    for p, (cu, cv) in zip(ptex, uv):
        leaf = plan.lookup[p, 0 if cu == 0 else G - 1, 0 if cv == 0 else G - 1]
        assert plan.leaf_kind[leaf] == REGULAR
    # continuity across a refined corner face: both sides of each internal quadtree edge
    u = np.linspace(0, 1, 33)
    for p in ptex:
        a = s.evaluate(np.full(33, p), u, np.full(33, 0.5 - 1e-13), order=0).position
        b = s.evaluate(np.full(33, p), u, np.full(33, 0.5 + 1e-13), order=0).position
        assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-10


def test_edge_and_corner_with_semi_sharp_creases_goes_through_refine():
    """Semi-sharp creases on an edge_and_corner cage: refine(cage, ceil(s)) carries the rule
    and Surface evaluates the refined cage; one more level gives the same surface."""
    cage, _ = _case("grid")
    topo = ccjax.analyse(cage)
    inner = [e for e in np.asarray(topo.edges) if not (topo.vertex_boundary[e[0]] and
                                                       topo.vertex_boundary[e[1]])][:3]
    c = cage.with_tags(boundary="edge_and_corner", creases=[list(map(int, e)) for e in inner],
                       crease_sharpness=1.0)
    with pytest.raises(ccjax.CageError, match=r"ccjax.refine\(cage, 1\).cage"):
        Surface(c)
    r1, r2 = ccjax.refine(c, 1), ccjax.refine(c, 2)
    assert r1.cage.tags.boundary == "edge_and_corner"
    rng = np.random.default_rng(4)
    f = rng.integers(0, topo.num_ptex, 30)
    u, v = rng.random(30), rng.random(30)
    pos = []
    for r in (r1, r2):
        ff, fu, fv, _, _ = r.map_ptex(f, u, v)
        pos.append(np.asarray(Surface(r.cage).evaluate(ff, fu, fv, order=0).position))
    np.testing.assert_allclose(pos[0], pos[1], rtol=0, atol=1e-14)
