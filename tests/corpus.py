"""The tests' one cage corpus: small hand-made cages, Spot, and the named, jittered cases
with their Surfaces built once per session (ccjax is imported only by ``to_cage`` /
``surface`` / ``topology``).

Every builder returns a ``CageCase``: plain ``vertices`` ((V, 3) float array), ``faces`` (list of
lists of vertex ids, counter-clockwise seen from outside) and metadata. ``valid_cases()`` and
``invalid_cases()`` list the corpus; ``jittered(case)`` moves every coordinate by a seeded
jitter (generic geometry); ``spot()`` reads Keenan Crane's Spot as ccjax ships it (the file
``builtin:spot`` names, byte-identical to the shared data folder's ``spot_control_mesh.obj``)
with the corpus's own tiny OBJ reader. ``case(name)`` / ``surface(name)``: the named
cases of ``CASE_BUILDERS``.

Layout of the fans (``boundary_fan``, ``interior_ev``): N sectors (N - 1 for a boundary vertex
of valence N), each an m x m grid of quads with its corner (0, 0) at the centre vertex 0 and its
two sides along spokes k and k + 1. Every vertex but the centre and the outer rim is regular.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared"
SPOT_DIR = SHARED / "data" / "keenan_spot"  # the original files
#: Spot refined twice and quadrangulated by its author (a reference for refinement)
SPOT_QUADS = SPOT_DIR / "spot_quadrangulated.obj"
#: Spot as ccjax ships it (``builtin:spot``); the one Spot every test reads
SPOT_PATH = Path(__file__).resolve().parents[1] / "ccjax" / "_data" / "cages" / "spot.obj"


@dataclasses.dataclass
class CageCase:
    name: str
    vertices: np.ndarray
    faces: list
    closed: bool = False
    planar: bool = False          # all z == 0 (and stays so under subdivision)
    boundary_loops: int = 0       # expected number of boundary loops
    meta: dict = dataclasses.field(default_factory=dict)
    # for invalid cases: what the error message should name
    error_id_sets: tuple = ()     # alternatives: tuples of ids; the message names all of one
    error_words: tuple = ()       # at least one of these words (case-insensitive)

    @property
    def num_vertices(self):
        return len(self.vertices)

    def __repr__(self):
        return f"CageCase({self.name}: {len(self.vertices)} v, {len(self.faces)} f)"


# --------------------------------------------------------------------------- valid cages

def cube():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64)
    f = [[0, 3, 2, 1],   # bottom (z = 0), normal -z
         [4, 5, 6, 7],   # top
         [0, 1, 5, 4],   # y = 0
         [1, 2, 6, 5],   # x = 1
         [2, 3, 7, 6],   # y = 1
         [3, 0, 4, 7]]   # x = 0
    return CageCase("cube", v, f, closed=True, meta={"valence_hist": {3: 8}})


def grid(n=4, m=3, z=0.0):
    """Planar open (n x m)-quad grid in the xy plane, normal +z. Vertex (i, j) (i along x, j
    along y) has id j * (n + 1) + i; face (i, j) has id j * n + i and starts at vertex (i, j)."""
    vid = lambda i, j: j * (n + 1) + i                                 # noqa: E731
    v = np.array([[i, j, z] for j in range(m + 1) for i in range(n + 1)], dtype=np.float64)
    f = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
         for j in range(m) for i in range(n)]
    hist = {2: 4}
    if 2 * (n - 1) + 2 * (m - 1):
        hist[3] = 2 * (n - 1) + 2 * (m - 1)
    if (n - 1) * (m - 1):
        hist[4] = (n - 1) * (m - 1)
    return CageCase(f"grid{n}x{m}", v, f, planar=(z == 0.0), boundary_loops=1,
                    meta={"valence_hist": hist, "n": n, "m": m,
                          "corners": [vid(0, 0), vid(n, 0), vid(n, m), vid(0, m)]})


def _fan(N, m, boundary, name):
    sectors = N - 1 if boundary else N
    total = np.pi if (boundary and N > 2) else (np.pi / 2 if boundary else 2 * np.pi)
    angle = total / sectors
    spokes = N                              # boundary: spokes 0..N-1; interior: spoke N == 0
    dirs = [np.array([np.cos(k * angle), np.sin(k * angle), 0.0]) for k in range(spokes)]
    ids, pts = {}, []

    def key(k, i, j):
        if i == 0 and j == 0:
            return ("c",)
        kk = (k + 1) % spokes if not boundary else k + 1
        if j == 0:
            return ("s", k % spokes, i)
        if i == 0:
            return ("s", kk, j)
        return ("in", k, i, j)

    def vid(k, i, j):
        kk = key(k, i, j)
        if kk not in ids:
            kn = (k + 1) % spokes if not boundary else k + 1
            ids[kk] = len(pts)
            pts.append((i * dirs[k % spokes] + j * dirs[kn]) / m)
        return ids[kk]

    vid(0, 0, 0)
    faces = []
    for k in range(sectors):
        for j in range(m):
            for i in range(m):
                faces.append([vid(k, i, j), vid(k, i + 1, j), vid(k, i + 1, j + 1), vid(k, i, j + 1)])
    meta = {"centre": 0, "valence": N, "m": m, "centre_faces": [k * m * m for k in range(sectors)],
            "ev": {0: (N, boundary)}}
    return CageCase(name, np.array(pts, dtype=np.float64), faces, planar=True, boundary_loops=1,
                    meta=meta)


def boundary_fan(N, m=2):
    """A boundary vertex (id 0) of valence N: N - 1 quads around it, each the corner of an m x m
    grid sector; N = 2 is a plain m x m grid with vertex 0 a corner."""
    return _fan(N, m, True, f"bfan{N}")


def interior_ev(N, m=2):
    """An interior vertex (id 0) of valence N inside N m x m grid sectors (open outer rim)."""
    return _fan(N, m, False, f"iev{N}")


def capped_prism():
    """Closed: a pentagonal prism whose top is a pyramid: 1 pentagon, 5 quads, 5 triangles.
    Valences: bottom ring 3, top ring 4, apex (id 10) 5."""
    ang = 2 * np.pi * np.arange(5) / 5
    bottom = np.stack([np.cos(ang), np.sin(ang), np.zeros(5)], axis=1)
    top = np.stack([np.cos(ang), np.sin(ang), np.ones(5)], axis=1)
    v = np.concatenate([bottom, top, [[0.0, 0.0, 1.7]]])
    f = [[4, 3, 2, 1, 0]]                                   # bottom, seen from below
    f += [[i, (i + 1) % 5, 5 + (i + 1) % 5, 5 + i] for i in range(5)]
    f += [[5 + i, 5 + (i + 1) % 5, 10] for i in range(5)]
    return CageCase("capped_prism", v, f, closed=True,
                    meta={"valence_hist": {3: 5, 4: 5, 5: 1}, "ptex": 5 + 5 + 15})


def tri_pent_mix():
    """Closed: a pentagonal antiprism-like drum: two pentagons (top/bottom) joined by ten
    triangles. Every vertex has valence 4 but is next to non-quads."""
    ang = 2 * np.pi * np.arange(5) / 5
    bottom = np.stack([np.cos(ang), np.sin(ang), np.zeros(5)], axis=1)
    top = np.stack([np.cos(ang + np.pi / 5), np.sin(ang + np.pi / 5), np.ones(5)], axis=1)
    v = np.concatenate([bottom, top])
    f = [[4, 3, 2, 1, 0], [5, 6, 7, 8, 9]]
    for i in range(5):
        f.append([i, (i + 1) % 5, 5 + i])
        f.append([(i + 1) % 5, 5 + (i + 1) % 5, 5 + i])
    return CageCase("antiprism", v, f, closed=True, meta={"valence_hist": {4: 10}, "ptex": 40})


def pentagon_flower():
    """Planar open: a pentagon (face 0) with a quad on every edge and a triangle at every
    corner (between neighbouring quads). 15 vertices, 11 faces."""
    ang = 2 * np.pi * np.arange(5) / 5
    a = np.stack([np.cos(ang), np.sin(ang), np.zeros(5)], axis=1)               # 0..4
    d = 0.45
    om = np.stack([2.2 * np.cos(ang - d), 2.2 * np.sin(ang - d), np.zeros(5)], axis=1)  # 5..9
    op = np.stack([2.2 * np.cos(ang + d), 2.2 * np.sin(ang + d), np.zeros(5)], axis=1)  # 10..14
    v = np.concatenate([a, om, op])
    f = [[0, 1, 2, 3, 4]]
    for i in range(5):
        j = (i + 1) % 5
        f.append([j, i, 10 + i, 5 + j])        # quad outside edge i -> j
        f.append([i, 5 + i, 10 + i])           # triangle at corner i
    # the quad shares edge i -> j with the pentagon, so it runs j -> i
    return CageCase("pentagon_flower", v, f, planar=True, boundary_loops=1,
                    meta={"valence_hist": {4: 5, 3: 10}, "ptex": 5 + 5 + 15, "loop_lengths": [10]})


def planar_irregular():
    r"""Planar open cage with irregular valences, triangles and a pentagon, drawn on a 3 x 3 block:

        y=3  12---13---14---15        vertex 5: interior valence 5
             |    |   / |    |        vertex 16: interior valence 3
        y=2  8----9-16--10--11        vertex 14: boundary valence 4
             |    |     |    |        corners 0, 3, 12, 15: boundary valence 2
        y=1  4----5-----6----7        faces 1 and 9 triangles, face 5 a pentagon
             |   / \    |    |
        y=0  0--1---17--2----3
    """
    P = {0: (0, 0), 1: (1, 0), 2: (2, 0), 3: (3, 0), 4: (0, 1), 5: (1, 1), 6: (2, 1), 7: (3, 1),
         8: (0, 2), 9: (1, 2), 10: (2, 2), 11: (3, 2), 12: (0, 3), 13: (1, 3), 14: (2, 3),
         15: (3, 3), 16: (1.5, 2.05), 17: (1.5, 0)}
    v = np.array([[P[i][0], P[i][1], 0.0] for i in range(18)], dtype=np.float64)
    f = [[0, 1, 5, 4],
         [1, 17, 5],                 # triangle
         [17, 2, 6, 5],
         [2, 3, 7, 6],
         [4, 5, 9, 8],
         [5, 6, 10, 16, 9],          # pentagon
         [6, 7, 11, 10],
         [8, 9, 13, 12],
         [9, 16, 14, 13],
         [16, 10, 14],               # triangle
         [10, 11, 15, 14]]
    return CageCase("planar_irregular", v, f, planar=True, boundary_loops=1,
                    meta={"ptex": 8 + 3 + 5 + 3, "ev": {5: (5, False), 16: (3, False), 14: (4, True),
                                                       0: (2, True), 3: (2, True), 12: (2, True),
                                                       15: (2, True)},
                          "loop_lengths": [13]})


def two_boundary_loops():
    """An open annulus (a 4 x 1 ring of quads around a square hole): two boundary loops."""
    # outer square 0..7 (ccw), inner square 8..15 (ccw), 8 quads
    outer = [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    inner = [(0.5, 0.5), (1, 0.5), (1.5, 0.5), (1.5, 1), (1.5, 1.5), (1, 1.5), (0.5, 1.5), (0.5, 1)]
    v = np.array([[x, y, 0.0] for x, y in outer + inner], dtype=np.float64)
    f = [[i, (i + 1) % 8, 8 + (i + 1) % 8, 8 + i] for i in range(8)]
    return CageCase("annulus", v, f, planar=True, boundary_loops=2,
                    meta={"loop_lengths": [8, 8]})


def cube_with_unused():
    """The cube plus two vertices in no face (ids 8 and 9): reported, not refused."""
    c = cube()
    v = np.concatenate([c.vertices, [[5.0, 5.0, 5.0], [-3.0, 2.0, 1.0]]])
    return CageCase("cube_unused", v, c.faces, closed=True, meta={"unused": [8, 9]})


def interior_valence2():
    """The cube with its top face split by a vertex (id 8) joined to two opposite corners: an
    interior vertex of valence 2 (valid topology; refused later by the evaluator)."""
    c = cube()
    v = np.concatenate([c.vertices, [[0.5, 0.5, 1.2]]])
    f = [face for face in c.faces if face != [4, 5, 6, 7]]
    f += [[4, 5, 6, 8], [4, 8, 6, 7]]
    return CageCase("interior_valence2", v, f, closed=True, meta={"ev": {8: (2, False)}})


def spot():
    """Keenan Crane's Spot (188 vertices, 180 faces: 160 quads, 4 triangles, 16 pentagons)."""
    v, f = read_obj(SPOT_PATH)
    return CageCase("spot", v, f, closed=True, meta={"ptex": 252})


def read_obj(path):
    """Tiny OBJ reader: 'v x y z' and 'f a[/b[/c]] ...' lines (1-based, negatives relative)."""
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts[0] == "f":
                idx = []
                for tok in parts[1:]:
                    i = int(tok.split("/")[0])
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                faces.append(idx)
    return np.array(verts, dtype=np.float64), faces


def jittered(case, scale=0.05, seed=0):
    """The same cage with every coordinate (z too) moved by a seeded uniform jitter."""
    rng = np.random.default_rng(seed)
    v = case.vertices + rng.uniform(-scale, scale, case.vertices.shape)
    return dataclasses.replace(case, name=case.name + "_jit", vertices=v, planar=False)


def valid_cases():
    cases = [cube(), grid(4, 3), grid(1, 1), grid(1, 4), two_boundary_loops()]
    cases += [boundary_fan(N) for N in range(2, 9)]
    cases += [interior_ev(N) for N in (3, 5, 6, 8, 12)]
    cases += [capped_prism(), tri_pent_mix(), pentagon_flower(), planar_irregular(),
              cube_with_unused(), interior_valence2()]
    return cases


# --------------------------------------------------------------------------- invalid cages

def non_manifold_edge():
    """Three quads on the edge (5, 7): faces 0, 1 and 2."""
    v = np.array([[0, 0, 0], [2, 1, 0], [1, 1, 1], [0, 1, 0], [2, 0, 0], [1, 0, 0],
                  [1, 0, 1], [1, 1, 0]], dtype=np.float64)
    f = [[0, 5, 7, 3], [5, 4, 1, 7], [7, 5, 6, 2]]
    return CageCase("non_manifold_edge", v, f, error_id_sets=((5, 7), (0, 1, 2)),
                    error_words=("edge", "manifold", "faces"))


def bow_tie():
    """Two quads that share only vertex 2 (two separate fans of faces at it)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 1, 0], [2, 2, 0], [1, 2, 0]],
                 dtype=np.float64)
    f = [[0, 1, 2, 3], [2, 4, 5, 6]]
    return CageCase("bow_tie", v, f, error_id_sets=((2,),),
                    error_words=("vertex", "fan", "manifold", "bow"))


def flipped_face():
    """The cube with face 4 ([2, 3, 7, 6]) listed clockwise: its four edges run the same way
    as its neighbours'."""
    c = cube()
    f = [list(face) for face in c.faces]
    f[4] = f[4][::-1]
    return CageCase("flipped_face", c.vertices, f, closed=True,
                    error_id_sets=((4,), (2, 3), (3, 7), (6, 7), (2, 6)),
                    error_words=("orient", "direction", "flip", "consistent", "same way"))


def degenerate_face():
    """A 3 x 1 grid plus face 3 = [3, 8, 8, 7] with a repeated vertex."""
    g = grid(3, 1)
    v = np.concatenate([g.vertices, [[4.0, 0.5, 0.0]]])
    f = [list(x) for x in g.faces] + [[3, 8, 8, 7]]
    return CageCase("degenerate_face", v, f, error_id_sets=((3,), (8,)),
                    error_words=("repeat", "degenerate", "twice", "duplicate"))


def repeated_face():
    """A 3 x 2 grid plus face 6 repeating face 4 ([5, 6, 10, 9])."""
    g = grid(3, 2)
    f = [list(x) for x in g.faces] + [list(g.faces[4])]
    return CageCase("repeated_face", g.vertices, f,
                    error_id_sets=((4, 6), (5, 6), (6, 10), (9, 10), (5, 9)),
                    error_words=("repeat", "duplicate", "twice", "same", "edge", "manifold"))


def nan_vertex():
    """The cube with vertex 5 at (nan, 0, 1)."""
    c = cube()
    v = c.vertices.copy()
    v[5, 0] = np.nan
    return CageCase("nan_vertex", v, c.faces, closed=True, error_id_sets=((5,),),
                    error_words=("nan", "finite", "inf"))


def invalid_cases():
    return [non_manifold_edge(), bow_tie(), flipped_face(), degenerate_face(), repeated_face(),
            nan_vertex()]


# --------------------------------------------------------------------------- named cases

def torus(n=6, m=5, R=2.0, r=0.7):
    """Closed regular quad torus: every vertex interior of valence 4."""
    vid = lambda i, j: (j % m) * n + (i % n)                                     # noqa: E731
    V = []
    for j in range(m):
        for i in range(n):
            a, b = 2 * np.pi * i / n, 2 * np.pi * j / m
            V.append([(R + r * np.cos(b)) * np.cos(a), (R + r * np.cos(b)) * np.sin(a), r * np.sin(b)])
    F = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)] for j in range(m) for i in range(n)]
    return CageCase(f"torus{n}x{m}", np.array(V, dtype=np.float64), F, closed=True)


def tube(n=6, m=3, R=1.0, h=0.6):
    """Open quad cylinder: n around, m rows; boundary vertices valence 3, interior 4 (regular)."""
    vid = lambda i, j: j * n + (i % n)                                           # noqa: E731
    V = [[R * np.cos(2 * np.pi * i / n), R * np.sin(2 * np.pi * i / n), h * j]
         for j in range(m + 1) for i in range(n)]
    F = [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)] for j in range(m) for i in range(n)]
    return CageCase(f"tube{n}x{m}", np.array(V, dtype=np.float64), F, boundary_loops=2)


def _spot():
    return jittered(spot(), scale=0.01)


CASE_BUILDERS = {
    "torus": lambda: jittered(torus()),
    "tube": lambda: jittered(tube()),
    "cube": lambda: jittered(cube()),
    **{f"iev{N}": (lambda N=N: jittered(interior_ev(N))) for N in (3, 5, 6, 8, 12)},
    **{f"bfan{N}": (lambda N=N: jittered(boundary_fan(N))) for N in (2, 3, 4, 5, 6, 7)},
    "capped_prism": lambda: jittered(capped_prism()),
    "antiprism": lambda: jittered(tri_pent_mix()),
    "pentagon_flower": lambda: jittered(pentagon_flower()),
    "planar_irregular": lambda: jittered(planar_irregular()),
    "spot": _spot,
}
ALL_CASES = tuple(CASE_BUILDERS)
REGULAR_ONLY = ("torus", "tube")   # cages that need no eigenbasis tables
SLOW_CASES = ("spot", "iev6", "iev8", "bfan3", "cube", "antiprism")   # each costs a compilation (~2 s) per session


def case_params(names):
    """pytest params for case names, the SLOW_CASES marked slow."""
    import pytest
    return [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_CASES else n for n in names]


@functools.lru_cache(maxsize=None)
def case(name):
    return CASE_BUILDERS[name]()


def planar_version(name, seed=3, scale=0.05):
    """The same topology with vertices in the z = 0 plane (xy jittered) or None if the case is
    not planar."""
    base = {"cube": None, "torus": None, "tube": None, "capped_prism": None, "antiprism": None, "spot": None,
            "pentagon_flower": pentagon_flower, "planar_irregular": planar_irregular}
    if name.startswith("iev"):
        c = interior_ev(int(name[3:]))
    elif name.startswith("bfan"):
        c = boundary_fan(int(name[4:]))
    else:
        b = base[name]
        if b is None:
            return None
        c = b()
    rng = np.random.default_rng(seed)
    X = c.vertices.copy()
    X[:, :2] += rng.uniform(-scale, scale, (len(X), 2))
    X[:, 2] = 0.0
    return X


def to_cage(c):
    import ccjax
    return ccjax.Cage(np.asarray(c.vertices, dtype=np.float64), c.faces)


def surface_class():
    import ccjax
    S = getattr(ccjax, "Surface", None)
    if S is None:
        from ccjax._eval.surface import Surface as S
    return S


@functools.lru_cache(maxsize=None)
def surface(name):
    """The ccjax Surface of case ``name`` (built once per test session)."""
    return surface_class()(to_cage(case(name)))


def tables_available():
    try:
        import ccjax._eigen.tables  # noqa: F401
    except ImportError:
        return False
    return True


def needs_tables(name):
    return name not in REGULAR_ONLY


@functools.lru_cache(maxsize=None)
def topology(name):
    import ccjax
    return ccjax.analyse(to_cage(case(name)))


@functools.lru_cache(maxsize=None)
def spot_surface():
    """The ccjax Surface of Spot as shipped (not jittered), built once per session."""
    return surface_class()(to_cage(spot()))
