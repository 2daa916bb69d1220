"""OpenSubdiv face-varying (UV) references for ``ccjax.evaluate_uv`` (issue 18).

``python tests/osd_fvar_reference.py`` evaluates the UV channel of every shape of
``SHAPES`` (OpenSubdiv's regression shapes with UVs, and Spot) in every
``FVarLinearInterpolation`` mode with ``benchmarks/opensubdiv/osd_fvar`` (build it with
``sh benchmarks/opensubdiv/build.sh``; OpenSubdiv 3.5, adaptive level 10 considering the
channel, smooth face-varying patches, double precision) and stores
``tests/data/osd_fvar/NAME.npz``: the cage (as ``ccjax.write_obj`` writes it, sharpness
rounded to float32 as OpenSubdiv stores it), the queries (face, u, v) and per mode
(``uv_M``, ``du_M``, ``dv_M``, M = 0..5). Half of the queries are random, 2^-8 away from
every ptex corner; the other half lie 2^-9.5 .. 2^-8 from a corner (2^-8.5 .. 2^-7 on the
sub-faces of n-gons, a level deeper in OpenSubdiv's hierarchy). OpenSubdiv's patches
are exact there too (its end caps approximate only inside the last 2^-10 around an
irregular vertex), so the references are exact to round-off.
"""

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "benchmarks" / "opensubdiv" / "osd_fvar"
DATA = Path(__file__).resolve().parent / "data" / "osd_fvar"
SHAPES_DIR = ROOT.parent / "shared" / "reference" / "opensubdiv_shapes"
SHAPES = ("catmark_fvar_bound0", "catmark_fvar_bound1", "catmark_fvar_bound2", "catmark_fvar_bound3",
          "catmark_fvar_bound4", "catmark_fvar_project0", "spot")
QUERIES = 200
LOW = 2.0 ** -8


def cage_of(name):
    """The shape as ccjax reads it, sharpness rounded to float32 (OpenSubdiv's)."""
    import ccjax

    path = ccjax.builtin_cage("spot") if name == "spot" else SHAPES_DIR / f"{name}.obj"
    c = ccjax.read_obj(path)
    t = c.tags
    return c.with_tags(crease_sharpness=np.asarray(t.crease_sharpness, np.float32).astype(np.float64),
                       corner_sharpness=np.asarray(t.corner_sharpness, np.float32).astype(np.float64))


def queries(topo, seed):
    """Seeded (face, u, v); the sub-faces of n-gons are a level deeper in OpenSubdiv's
    adaptive hierarchy, so their near-corner band is twice as far out."""
    rng = np.random.default_rng(seed)
    P = topo.num_ptex
    n = QUERIES // 2
    f = rng.integers(0, P, QUERIES)
    u = LOW + (1 - 2 * LOW) * rng.random(QUERIES)
    v = LOW + (1 - 2 * LOW) * rng.random(QUERIES)
    sub = (topo.face_sizes[topo.ptex_face[f[n:]]] != 4)[:, None]
    d = 2.0 ** (rng.uniform(-9.5, -8, (n, 2)) + sub)  # near a random corner of the ptex face
    corner = rng.integers(0, 4, n)
    u[n:] = np.where(corner % 3 == 0, d[:, 0], 1 - d[:, 0])
    v[n:] = np.where(corner < 2, d[:, 1], 1 - d[:, 1])
    return f, u, v


def load(name):
    """(Cage, npz) of a stored case."""
    import ccjax

    z = np.load(DATA / f"{name}.npz")
    tags = dict(creases=z["creases"].reshape(-1, 2), crease_sharpness=z["crease_sharpness"],
                corners=z["corners"], corner_sharpness=z["corner_sharpness"],
                boundary=str(z["boundary"]))
    return ccjax.Cage.from_flat(z["vertices"], z["face_vertices"], z["face_offsets"], uvs=z["uvs"],
                                face_uvs=z["face_uvs"], tags=tags), z


def run(cage, f, u, v, mode):
    import ccjax

    with tempfile.TemporaryDirectory() as d:
        q, o, c = Path(d) / "q.txt", Path(d) / "o.txt", Path(d) / "c.obj"
        np.savetxt(q, np.c_[f, u, v], fmt=["%d", "%.17g", "%.17g"])
        ccjax.write_obj(c, cage)
        args = [str(HARNESS), str(c), "--fvar", str(mode), "--queries", str(q), "--out", str(o)]
        if cage.tags.boundary == "edge_and_corner":
            args.append("--edge-and-corner")
        subprocess.run(args, check=True)
        out = np.loadtxt(o).reshape(-1, 9)
    return out[:, 3:5], out[:, 5:7], out[:, 7:9]


def main():
    import ccjax

    DATA.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(SHAPES):
        cage = cage_of(name)
        topo = ccjax.analyse(cage)
        P = topo.num_ptex
        f, u, v = queries(topo, seed=100 + k)
        t = cage.tags
        arrays = dict(vertices=cage.vertices, face_vertices=cage.face_vertices,
                      face_offsets=cage.face_offsets, uvs=cage.uvs, face_uvs=cage.face_uvs,
                      creases=t.creases, crease_sharpness=t.crease_sharpness, corners=t.corners,
                      corner_sharpness=t.corner_sharpness, boundary=t.boundary,
                      face=f, u=u, v=v)
        for mode in range(6):
            arrays[f"uv_{mode}"], arrays[f"du_{mode}"], arrays[f"dv_{mode}"] = run(cage, f, u, v, mode)
        np.savez_compressed(DATA / f"{name}.npz", **arrays)
        print(f"{name}: {P} ptex faces, {f.size} queries, 6 modes", file=sys.stderr)


if __name__ == "__main__":
    main()
