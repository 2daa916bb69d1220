"""ccjax.analyse / Topology against the independent oracle helpers and hand-counted corpus data."""

import dataclasses
import re

import numpy as np
import pytest

import corpus
import oracle as o
from ccjax import Cage, CageError, Topology, analyse

try:
    from ccjax import VertexKind
except ImportError:  # pragma: no cover - spec values
    VertexKind = None

UNUSED, REG_INT, REG_BND, INT_EV, BND_EV = 0, 1, 2, 3, 4

SPOT = corpus.spot()
VALID = corpus.valid_cases() + [SPOT]
IDS = [c.name for c in VALID]


def topo_of(case):
    return analyse(Cage(case.vertices, case.faces))


@pytest.fixture(scope="module", params=VALID, ids=IDS)
def case_topo(request):
    case = request.param
    return case, topo_of(case)


# ------------------------------------------------------------------ basics

def test_vertex_kind_values():
    if VertexKind is None:
        pytest.skip("VertexKind not exported")
    assert [VertexKind.UNUSED, VertexKind.REGULAR_INTERIOR, VertexKind.REGULAR_BOUNDARY,
            VertexKind.INTERIOR_EV, VertexKind.BOUNDARY_EV] == [0, 1, 2, 3, 4]


def test_returns_frozen_topology():
    t = topo_of(corpus.cube())
    assert isinstance(t, Topology)
    with pytest.raises((dataclasses.FrozenInstanceError, AttributeError)):
        t.num_vertices = 3


def test_counts(case_topo):
    case, t = case_topo
    edges, _ = o.edge_list(case.faces)
    assert t.num_vertices == case.num_vertices
    assert t.num_faces == len(case.faces)
    assert t.num_edges == len(edges)
    assert t.num_corners == sum(len(f) for f in case.faces)
    assert t.num_ptex == o.ptex_count(case.faces)
    if "ptex" in case.meta:
        assert t.num_ptex == case.meta["ptex"]
    np.testing.assert_array_equal(t.face_sizes, [len(f) for f in case.faces])
    np.testing.assert_array_equal(t.face_vertices, np.concatenate(case.faces))
    np.testing.assert_array_equal(t.face_offsets, np.cumsum([0] + [len(f) for f in case.faces]))


def test_spot_ptex_and_valences():
    t = topo_of(SPOT)
    assert t.num_ptex == 160 + 4 * 3 + 16 * 5 == 252
    assert t.num_vertices == 188 and t.num_faces == 180
    assert not t.vertex_boundary.any() and len(t.boundary_loops) == 0
    assert set(np.unique(t.vertex_valence[t.vertex_kind == INT_EV])) == {3, 5, 6}
    assert t.num_vertices - t.num_edges + t.num_faces == 2        # genus 0


def test_corners(case_topo):
    case, t = case_topo
    k = 0
    for fi, f in enumerate(case.faces):
        n = len(f)
        for j in range(n):
            c = k + j
            assert t.corner_face[c] == fi and t.corner_index[c] == j
            assert t.corner_next[c] == k + (j + 1) % n
            assert t.corner_prev[c] == k + (j - 1) % n
        k += n


def test_edges_and_twins(case_topo):
    case, t = case_topo
    edges, index = o.edge_list(case.faces)
    efaces = o.edge_face_map(case.faces)
    np.testing.assert_array_equal(t.edges, np.array(edges).reshape(-1, 2))
    fv = t.face_vertices
    half = {(int(fv[c]), int(fv[t.corner_next[c]])): c for c in range(t.num_corners)}
    for c in range(t.num_corners):
        a, b = int(fv[c]), int(fv[t.corner_next[c]])
        e = index[(min(a, b), max(a, b))]
        assert t.corner_edge[c] == e
        tw = t.corner_twin[c]
        if len(efaces[(min(a, b), max(a, b))]) == 1:
            assert tw == -1
            assert t.face_neighbor[c] == -1
        else:
            assert tw == half[(b, a)]
            assert t.corner_twin[tw] == c
            assert t.corner_edge[tw] == e
            # the neighbour's edge points back
            g = t.face_neighbor[c]
            assert g == t.corner_face[tw]
            k = t.face_neighbor_edge[c]
            assert k == t.corner_index[tw]
            cg = t.face_offsets[g] + k
            assert t.face_neighbor[cg] == t.corner_face[c]
            assert t.face_neighbor_edge[cg] == t.corner_index[c]
            assert (fv[cg], fv[t.corner_next[cg]]) == (b, a)


def test_edge_faces_and_corners(case_topo):
    case, t = case_topo
    efaces = o.edge_face_map(case.faces)
    for e, (a, b) in enumerate(t.edges):
        fs = efaces[(min(a, b), max(a, b))]
        ef, ec = t.edge_faces[e], t.edge_corners[e]
        if len(fs) == 1:
            assert ef[1] == -1 and ec[1] == -1
            assert ef[0] == fs[0]
        else:
            assert sorted(ef.tolist()) == sorted(fs)
        assert ef[0] == fs[0]                                  # the face met first
        for k in range(2):
            if ec[k] >= 0:
                assert t.corner_edge[ec[k]] == e and t.corner_face[ec[k]] == ef[k]
        # the first corner runs a -> b (the edge's orientation)
        assert t.face_vertices[ec[0]] == a and t.face_vertices[t.corner_next[ec[0]]] == b


def test_valences_and_kinds(case_topo):
    case, t = case_topo
    val = o.vertex_valences(case.num_vertices, case.faces)
    bn = o.boundary_neighbours(case.num_vertices, case.faces)
    used = {i for f in case.faces for i in f}
    np.testing.assert_array_equal(t.vertex_valence, val)
    assert t.vertex_kind.dtype == np.int8 and t.vertex_boundary.dtype == bool
    for name in ("corner_twin", "corner_edge", "edges", "vertex_fan", "ptex_offsets", "face_neighbor"):
        assert np.issubdtype(getattr(t, name).dtype, np.integer), name
    np.testing.assert_array_equal(t.vertex_boundary, [v in bn for v in range(case.num_vertices)])
    for v in range(case.num_vertices):
        if v not in used:
            want = UNUSED
        elif v in bn:
            want = REG_BND if val[v] == 3 else BND_EV
        else:
            want = REG_INT if val[v] == 4 else INT_EV
        assert t.vertex_kind[v] == want, v
    np.testing.assert_array_equal(np.sort(t.unused_vertices), sorted(set(range(case.num_vertices)) - used))
    if "valence_hist" in case.meta:
        hist = np.bincount(t.vertex_valence)
        assert {k: int(hist[k]) for k in np.flatnonzero(hist)} == case.meta["valence_hist"]
    for vid, (valence, boundary) in case.meta.get("ev", {}).items():
        assert t.vertex_valence[vid] == valence and t.vertex_boundary[vid] == boundary
        regular = valence == (3 if boundary else 4)
        assert t.vertex_kind[vid] == [[INT_EV, BND_EV], [REG_INT, REG_BND]][regular][boundary]


def test_fan_and_grid_valences():
    g = corpus.grid(4, 3)
    t = topo_of(g)
    for c in g.meta["corners"]:
        assert t.vertex_valence[c] == 2 and t.vertex_kind[c] == BND_EV
    for N in range(2, 9):
        t = topo_of(corpus.boundary_fan(N))
        assert t.vertex_valence[0] == N and t.vertex_boundary[0]
        assert t.vertex_kind[0] == (REG_BND if N == 3 else BND_EV)
    for N in (3, 5, 6, 8, 12):
        t = topo_of(corpus.interior_ev(N))
        assert t.vertex_valence[0] == N and not t.vertex_boundary[0] and t.vertex_kind[0] == INT_EV


def test_unused_vertices_reported_not_refused():
    t = topo_of(corpus.cube_with_unused())
    np.testing.assert_array_equal(t.unused_vertices, [8, 9])
    assert t.vertex_kind[8] == t.vertex_kind[9] == UNUSED
    assert t.vertex_valence[8] == 0
    assert t.vertex_fan_offsets[9] == t.vertex_fan_offsets[8] == t.vertex_fan_offsets[10]


def test_interior_valence2_is_valid_topology():
    t = topo_of(corpus.interior_valence2())
    assert t.vertex_valence[8] == 2 and not t.vertex_boundary[8] and t.vertex_kind[8] == INT_EV


# ------------------------------------------------------------------ boundary loops

def test_boundary_loops(case_topo):
    case, t = case_topo
    fv = t.face_vertices
    bhalf = {(int(fv[c]), int(fv[t.corner_next[c]])) for c in range(t.num_corners) if t.corner_twin[c] < 0}
    assert len(t.boundary_loops) == (0 if case.closed else case.boundary_loops)
    seen = set()
    for loop in t.boundary_loops:
        loop = [int(x) for x in loop]
        assert len(set(loop)) == len(loop)
        for i in range(len(loop)):
            h = (loop[i], loop[(i + 1) % len(loop)])
            assert h in bhalf, f"{h} is not a boundary half-edge"
            seen.add(h)
    assert seen == bhalf
    if "loop_lengths" in case.meta:
        assert sorted(len(lp) for lp in t.boundary_loops) == sorted(case.meta["loop_lengths"])


def test_grid_boundary_loop_runs_counter_clockwise():
    g = corpus.grid(4, 3)
    (loop,) = topo_of(g).boundary_loops
    p = g.vertices[np.asarray(loop), :2]
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    assert area == pytest.approx(12.0)             # the whole grid, counter-clockwise seen from +z


# ------------------------------------------------------------------ fans

def test_vertex_fans(case_topo):
    case, t = case_topo
    fv = t.face_vertices
    assert t.vertex_fan_offsets.shape == (t.num_vertices + 1,)
    assert t.vertex_fan.shape == (t.num_corners,)
    assert sorted(t.vertex_fan.tolist()) == list(range(t.num_corners))
    for v in range(t.num_vertices):
        fan = t.vertex_fan[t.vertex_fan_offsets[v]:t.vertex_fan_offsets[v + 1]]
        assert sorted(fan.tolist()) == np.flatnonzero(fv == v).tolist()
        if len(fan) == 0:
            continue
        for a, b in zip(fan[:-1], fan[1:]):
            assert t.corner_twin[t.corner_prev[a]] == b
        last = t.corner_twin[t.corner_prev[fan[-1]]]
        if t.vertex_boundary[v]:
            assert t.corner_twin[fan[0]] == -1          # starts on its boundary half-edge
            assert last == -1
            assert len(fan) == t.vertex_valence[v] - 1
        else:
            assert last == fan[0]
            assert len(fan) == t.vertex_valence[v]


@pytest.mark.parametrize("case", [corpus.grid(4, 3), corpus.planar_irregular(), corpus.interior_ev(5),
                                  corpus.boundary_fan(6), corpus.pentagon_flower()], ids=lambda c: c.name)
def test_fans_counter_clockwise_geometrically(case):
    """In a planar cage (normal +z) the outgoing edges of a fan turn counter-clockwise."""
    t = topo_of(case)
    X = case.vertices
    fv = t.face_vertices
    for v in range(t.num_vertices):
        fan = t.vertex_fan[t.vertex_fan_offsets[v]:t.vertex_fan_offsets[v + 1]]
        d = X[fv[t.corner_next[fan]], :2] - X[v, :2]
        ang = np.arctan2(d[:, 1], d[:, 0])
        if t.vertex_boundary[v]:                       # append the last (incoming-boundary) edge
            d_last = X[fv[t.corner_prev[fan[-1]]], :2] - X[v, :2]
            ang = np.append(ang, np.arctan2(d_last[1], d_last[0]))
        steps = np.mod(np.diff(ang), 2 * np.pi)
        assert np.all((steps > 0) & (steps < np.pi)), (v, steps)
        total = steps.sum() + (0 if t.vertex_boundary[v] else np.mod(ang[0] - ang[-1], 2 * np.pi))
        assert total < 2 * np.pi + 1e-9 if t.vertex_boundary[v] else total == pytest.approx(2 * np.pi)


# ------------------------------------------------------------------ ptex

def test_ptex(case_topo):
    case, t = case_topo
    sizes = [len(f) for f in case.faces]
    per = [1 if n == 4 else n for n in sizes]
    np.testing.assert_array_equal(t.ptex_offsets, np.cumsum([0] + per))
    want_face = [f for f, k in enumerate(per) for _ in range(k)]
    want_sub = [j if sizes[f] != 4 else 0 for f, k in enumerate(per) for j in range(k)]
    np.testing.assert_array_equal(t.ptex_face, want_face)
    np.testing.assert_array_equal(t.ptex_subface, want_sub)
    for p in range(t.num_ptex):
        assert t.ptex_offsets[t.ptex_face[p]] + t.ptex_subface[p] == p


# ------------------------------------------------------------------ invalid cages

def _names(msg, ids):
    nums = {int(x) for x in re.findall(r"(?<![\d.])\d+(?![\d.])", msg)}
    return all(i in nums for i in ids)


@pytest.mark.parametrize("case", corpus.invalid_cases(), ids=lambda c: c.name)
def test_invalid_cage_refused(case):
    with pytest.raises(CageError) as info:
        analyse(Cage(case.vertices, case.faces))
    msg = str(info.value)
    assert any(w in msg.lower() for w in case.error_words), msg
    assert any(_names(msg, ids) for ids in case.error_id_sets), msg
    assert isinstance(info.value, ValueError)


def test_nan_names_vertex_and_inf_too():
    c = corpus.cube()
    v = c.vertices.copy()
    v[6, 2] = np.inf
    with pytest.raises(CageError, match=r"\b6\b"):
        analyse(Cage(v, c.faces))


def test_non_manifold_edge_names_edge_or_faces():
    case = corpus.non_manifold_edge()
    with pytest.raises(CageError) as info:
        analyse(Cage(case.vertices, case.faces))
    msg = str(info.value)
    assert _names(msg, (5, 7)) or _names(msg, (0, 1, 2)), msg
