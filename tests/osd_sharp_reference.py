"""OpenSubdiv limit-surface references for exactly evaluated sharp features (issue 16): the
``edge_and_corner`` boundary rule and infinitely sharp creases and corners.

``python tests/osd_sharp_reference.py [darts|semi]`` writes every cage of ``cases()``
(``dart_cases()``, ``semi_cases()``; all three without an argument) as an OBJ (its
``t crease`` / ``t corner`` lines included), evaluates positions and first derivatives at
seeded random queries with ``benchmarks/opensubdiv/osd_eval`` (``--edge-and-corner`` for
that rule; build it with ``sh benchmarks/opensubdiv/build.sh``; OpenSubdiv 3.5, adaptive
level 10, infinitely sharp patches, double precision) and stores
``tests/data/osd_sharp/NAME.npz``: the cage (vertices, face_vertices, face_offsets,
creases, crease_sharpness, corners, corner_sharpness, boundary), the queries (face, u, v)
and OpenSubdiv's position, du, dv. Queries keep 2^-8 away from every ptex corner: there
OpenSubdiv's patches are exact (its Gregory end caps approximate only inside the last
2^-10 around an irregular vertex), so the references are exact to round-off.
"""

import subprocess
import sys
import tempfile
from pathlib import Path

import functools

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "benchmarks" / "opensubdiv" / "osd_eval"
DATA = Path(__file__).resolve().parent / "data" / "osd_sharp"
QUERIES = 400
LOW = 2.0 ** -8


def box(n=3, jitter=0.02, seed=5):
    """A closed box, every side an n x n grid of quads (jittered): (Cage, lattice points)."""
    import ccjax

    pts, faces = {}, []

    def vid(p):
        return pts.setdefault(tuple(np.round(p, 9)), len(pts))

    for axis in range(3):
        for side in (0, 1):
            for i in range(n):
                for j in range(n):
                    quad = []
                    for a, b in ((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)):
                        p = np.zeros(3)
                        p[axis], p[(axis + 1) % 3], p[(axis + 2) % 3] = side, a / n, b / n
                        quad.append(vid(p))
                    faces.append(quad if side == 1 else quad[::-1])
    lattice = np.array(list(pts))
    v = lattice + jitter * np.random.default_rng(seed).normal(size=lattice.shape)
    return ccjax.Cage(v, faces), lattice


def cases():
    """{name: tagged Cage}."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import corpus
    import ccjax
    from test_apps import holey_grid

    g = corpus.grid(4, 3)
    v = np.array(g.vertices, float)
    v[:, 2] = 0.3 * np.sin(1.3 * v[:, 0]) * np.cos(v[:, 1])
    grid = ccjax.Cage(v, g.faces)
    g4 = corpus.grid(4, 4)
    v4 = np.array(g4.vertices, float)
    v4[:, 2] = 0.3 * np.sin(1.3 * v4[:, 0]) * np.cos(v4[:, 1])
    row = [(10 + i, 11 + i) for i in range(4)]   # vertices 10..14: the middle row
    b, lat = box()
    edges = [tuple(map(int, e)) for e in ccjax.analyse(b).edges]

    def along_box(e, coords):
        pa, pb = lat[e[0]], lat[e[1]]
        return all(abs(pa[k] - c) < 1e-9 and abs(pb[k] - c) < 1e-9 for k, c in coords)

    cube_edges = [e for e in edges if sum(
        abs(lat[e[0]][k] - lat[e[1]][k]) < 1e-9 and min(abs(lat[e[0]][k]), abs(lat[e[0]][k] - 1))
        < 1e-9 for k in range(3)) == 2]
    equator = [e for e in edges if along_box(e, [(2, 1 / 3)])]
    bottom = [e for e in cube_edges if along_box(e, [(2, 0.0)])]
    inf = dict(crease_sharpness=10.0)
    return {
        "grid_edge_and_corner": grid.with_tags(boundary="edge_and_corner"),
        "holey_grid_edge_and_corner": holey_grid().with_tags(boundary="edge_and_corner"),
        "demosthenes_template_edge_and_corner": ccjax.read_obj(
            ROOT / "ccjax" / "_data" / "scans" / "demosthenes_template.obj").with_tags(
                boundary="edge_and_corner"),
        "quad_edge_and_corner": ccjax.Cage([[0, 0, 0], [1, 0, 0.2], [1, 1, 0], [0, 1, 0.3]],
                                           [[0, 1, 2, 3]]).with_tags(boundary="edge_and_corner"),
        # a crease across a grid, ending at the boundary (corners of two one-face sectors)
        "grid_crease": ccjax.Cage(v4, g4.faces).with_tags(creases=row, **inf),
        # all 12 edges of a box sharp: corners of three one-face sectors
        "box_edges": b.with_tags(creases=cube_edges, **inf),
        # a closed crease loop of regular crease vertices
        "box_equator": b.with_tags(creases=equator, **inf),
        # a loop through four valence-3 vertices: sectors of 1 and 2 faces (boundary EVs)
        "box_bottom_loop": b.with_tags(creases=bottom, **inf),
        # the same loop with edge_and_corner on an open cage: both rules together
        "grid_crease_edge_and_corner": ccjax.Cage(v4, g4.faces).with_tags(
            creases=row, boundary="edge_and_corner", **inf),
    }


SHAPES = ROOT.parent / "shared" / "reference" / "opensubdiv_shapes"
NEAR = (2.0 ** -9.5, 2.0 ** -8)  # the near-corner queries' distance range (OpenSubdiv exact)


def _bumpy(case, seed, lift=0.0):
    """A corpus case as a Cage with its z lifted by a smooth bump plus noise (not planar),
    vertex 0 by ``lift`` more."""
    import ccjax

    v = np.array(case.vertices, float)
    rng = np.random.default_rng(seed)
    v[:, 2] = 0.3 * np.sin(1.7 * v[:, 0] + 0.4) * np.cos(1.3 * v[:, 1]) \
        + 0.03 * rng.normal(size=len(v))
    v[0, 2] += lift
    return ccjax.Cage(v, case.faces)


def dart_cases():
    """{name: tagged Cage} of the configurations without rotational symmetry (issue 16):
    darts, sharp corners with sectors of several faces, sharp vertices without sharp edges
    (cone points), and three OpenSubdiv regression shapes that have them. Their queries are
    half uniform, half near a ptex corner (``NEAR``): the eigen expansion at levels 8-10."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import corpus
    import ccjax

    inf = dict(crease_sharpness=10.0)

    def spokes(case, which):
        ids = []
        for k in which:  # spoke k of corpus._fan: the centre, then ("s", k, i) outwards
            ray = [0] + [i for i in range(len(case.vertices))
                         if np.allclose(np.cross(case.vertices[i], _dir(case, k)), 0)
                         and case.vertices[i] @ _dir(case, k) > 1e-9]
            ray.sort(key=lambda i: case.vertices[i] @ _dir(case, k))
            ids += list(zip(ray[:-1], ray[1:]))
        return ids

    out = {}
    f5, f6, f7 = corpus.interior_ev(5, 3), corpus.interior_ev(6, 3), corpus.interior_ev(7, 3)
    out["fan5_dart"] = _bumpy(f5, 1).with_tags(creases=spokes(f5, [0]), **inf)
    out["fan7_dart"] = _bumpy(f7, 2).with_tags(creases=spokes(f7, [2]), **inf)
    out["fan6_corner"] = _bumpy(f6, 3).with_tags(creases=spokes(f6, [0, 2, 3]), **inf)
    out["fan5_cone"] = _bumpy(f5, 4, lift=0.6).with_tags(corners=[0], corner_sharpness=[10.0])
    g = corpus.grid(6, 6)
    vid = lambda i, j: j * 7 + i  # noqa: E731
    cr = [(vid(i, 3), vid(i + 1, 3)) for i in range(3)]  # boundary to a dart at (3, 3)
    cr += [(vid(i, 1), vid(i + 1, 1)) for i in range(3, 6)] + [(vid(4, 1), vid(4, 2))]  # a tee
    out["grid_dart_tee"] = _bumpy(g, 5).with_tags(creases=cr, corners=[vid(2, 5)],
                                                   corner_sharpness=[10.0], **inf)
    for name in ("catmark_inf_crease0", "catmark_inf_crease1", "catmark_cube_corner4"):
        out[name] = ccjax.read_obj(SHAPES / f"{name}.obj")
    return out


SEMI_SHAPES = ("catmark_car", "catmark_chaikin2", "catmark_cube_creases1", "catmark_cubes_semisharp",
               "catmark_pyramid_creases1", "catmark_tent_creases1", "catmark_torus_creases1")


def semi_cases():
    """{name: tagged Cage} of OpenSubdiv regression shapes with semi-sharp creases and
    corners (uniform and Chaikin, edge-only and edge_and_corner; the car: 314 creases of
    sharpness 6 and 346 extraordinary vertices), their sharpness rounded to float32 as
    OpenSubdiv stores it (so its references are exact for these numbers)."""
    import ccjax

    out = {}
    for name in SEMI_SHAPES:
        cage = ccjax.read_obj(ROOT.parent / "shared" / "reference" / "opensubdiv_shapes" / f"{name}.obj")
        t = cage.tags
        f32 = lambda x: np.asarray(x, np.float32).astype(np.float64)  # noqa: E731
        out[name] = cage.with_tags(crease_sharpness=f32(t.crease_sharpness),
                                   corner_sharpness=f32(t.corner_sharpness))
    return out


def _dir(case, k):
    N = case.meta["valence"]
    a = 2 * np.pi * k / N
    return np.array([np.cos(a), np.sin(a), 0.0])


def load(name):
    """(tagged Cage, npz) of a stored case."""
    import ccjax

    z = np.load(DATA / f"{name}.npz")
    tags = dict(creases=z["creases"].reshape(-1, 2), crease_sharpness=z["crease_sharpness"],
                corners=z["corners"], corner_sharpness=z["corner_sharpness"],
                boundary=str(z["boundary"]),
                crease_method=str(z["crease_method"]) if "crease_method" in z else "uniform")
    cage = ccjax.Cage.from_flat(z["vertices"], z["face_vertices"], z["face_offsets"])
    return cage.with_tags(tags), z


@functools.lru_cache(maxsize=None)
def surface(name, levels=0):
    """(tagged Cage, its Surface) of a stored case, refined ``levels`` times first (cached:
    catmark_car's Surface takes ~10 s to build)."""
    import ccjax

    cage = load(name)[0]
    if levels:
        cage = ccjax.refine(cage, levels).cage
    return cage, ccjax.Surface(cage)


def through_refine(cage, levels, face, u, v):
    """Limit positions of a tagged cage at its (face, u, v) through ``ccjax.refine(cage,
    level)`` for every level of ``levels``: the Surface of the refined cage at the mapped
    queries (``Refinement.map_ptex``). One (Q, 3) array per level."""
    import ccjax

    out = []
    for level in levels:
        r = ccjax.refine(cage, level)
        ff, fu, fv, _, _ = r.map_ptex(face, u, v)
        out.append(np.asarray(ccjax.Surface(r.cage).evaluate(ff, fu, fv, order=0).position))
    return out


def _queries(rng, P, near):
    f = rng.integers(0, P, QUERIES)
    u = LOW + (1 - LOW) * rng.random(QUERIES)
    v = LOW + (1 - LOW) * rng.random(QUERIES)
    if near:  # the second half near a ptex corner, NEAR away from it in both directions
        h = QUERIES // 2
        d = np.exp(rng.uniform(np.log(NEAR[0]), np.log(NEAR[1]), (2, QUERIES - h)))
        cu, cv = rng.integers(0, 2, (2, QUERIES - h))
        u[h:] = np.where(cu == 1, 1.0 - d[0], d[0])
        v[h:] = np.where(cv == 1, 1.0 - d[1], d[1])
    return f, u, v


def main(which="all"):
    import ccjax

    DATA.mkdir(parents=True, exist_ok=True)
    todo = [] if which != "all" else [(100 + k, name, cage, False)
                                         for k, (name, cage) in enumerate(sorted(cases().items()))]
    if which in ("all", "darts"):
        todo += [(300 + k, name, cage, True) for k, (name, cage) in enumerate(sorted(dart_cases().items()))]
    if which in ("all", "semi"):
        todo += [(500 + k, name, cage, False) for k, (name, cage) in enumerate(sorted(semi_cases().items()))]
    for seed, name, cage, near in todo:
        rng = np.random.default_rng(seed)
        P = int(ccjax.analyse(cage).num_ptex)
        f, u, v = _queries(rng, P, near)
        t = cage.tags
        with tempfile.TemporaryDirectory() as tmp:
            obj, q, out = (str(Path(tmp) / n) for n in ("c.obj", "q.txt", "o.txt"))
            ccjax.write_obj(obj, cage)
            np.savetxt(q, np.c_[f, u, v], fmt=["%d", "%.17g", "%.17g"])
            cmd = [str(HARNESS), obj, "--queries", q, "--out", out, "--order", "1"]
            if t.boundary == "edge_and_corner":
                cmd.append("--edge-and-corner")
            subprocess.run(cmd, check=True, capture_output=True)
            ref = np.loadtxt(out)[:, 3:]
        np.savez_compressed(DATA / f"{name}.npz", vertices=cage.vertices,
                            face_vertices=cage.face_vertices, face_offsets=cage.face_offsets,
                            creases=t.creases, crease_sharpness=t.crease_sharpness,
                            corners=t.corners, corner_sharpness=t.corner_sharpness,
                            boundary=t.boundary, crease_method=t.crease_method, face=f, u=u,
                            v=v, position=ref[:, 0:3],
                            du=ref[:, 3:6], dv=ref[:, 6:9])
        print(f"{name}: {QUERIES} queries on {P} ptex faces")


if __name__ == "__main__":
    import jax

    jax.config.update("jax_enable_x64", True)
    main(sys.argv[1] if len(sys.argv) > 1 else "all")
