"""OpenSubdiv limit-surface references for the ``edge_and_corner`` boundary rule (issue 16).

``python tests/osd_edge_corner_reference.py`` writes every cage of ``CASES`` as an untagged
OBJ, evaluates positions and first derivatives at seeded random queries with
``benchmarks/opensubdiv/osd_eval --edge-and-corner`` (build it with
``sh benchmarks/opensubdiv/build.sh``; OpenSubdiv 3.5, adaptive level 10, double precision)
and stores ``tests/data/osd_edge_corner/NAME.npz``: the cage (vertices, face_vertices,
face_offsets), the queries (face, u, v) and OpenSubdiv's position, du, dv. Queries keep
2^-8 away from every ptex corner: there OpenSubdiv's patches are exact B-spline patches
(its Gregory end caps approximate only inside the last 2^-10 around an extraordinary
vertex), so the references are exact to round-off.
"""

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "benchmarks" / "opensubdiv" / "osd_eval"
DATA = Path(__file__).resolve().parent / "data" / "osd_edge_corner"
QUERIES = 400
LOW = 2.0 ** -8


def cases():
    """{name: Cage}: a bumpy grid (regular corners), an open cage with 23 boundary EVs next
    to its corners, the fit demo's template (corners next to boundary EVs of valence 4) and
    a single quad (four sharp corners)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import cages
    import ccjax
    from test_apps import holey_grid

    g = cages.grid(4, 3)
    v = np.array(g.vertices, float)
    v[:, 2] = 0.3 * np.sin(1.3 * v[:, 0]) * np.cos(v[:, 1])
    return {"grid": ccjax.Cage(v, g.faces), "holey_grid": holey_grid(),
            "demosthenes_template": ccjax.read_obj(ROOT / "ccjax" / "_data" / "scans" /
                                                   "demosthenes_template.obj"),
            "quad": ccjax.Cage([[0, 0, 0], [1, 0, 0.2], [1, 1, 0], [0, 1, 0.3]], [[0, 1, 2, 3]])}


def main():
    import ccjax

    DATA.mkdir(parents=True, exist_ok=True)
    for k, (name, cage) in enumerate(sorted(cases().items())):
        rng = np.random.default_rng(100 + k)
        P = int(ccjax.analyse(cage).num_ptex)
        f = rng.integers(0, P, QUERIES)
        u = LOW + (1 - LOW) * rng.random(QUERIES)
        v = LOW + (1 - LOW) * rng.random(QUERIES)
        with tempfile.TemporaryDirectory() as tmp:
            obj, q, out = (str(Path(tmp) / n) for n in ("c.obj", "q.txt", "o.txt"))
            ccjax.write_obj(obj, cage)
            np.savetxt(q, np.c_[f, u, v], fmt=["%d", "%.17g", "%.17g"])
            subprocess.run([str(HARNESS), obj, "--queries", q, "--out", out, "--order", "1",
                            "--edge-and-corner"], check=True, capture_output=True)
            ref = np.loadtxt(out)[:, 3:]
        np.savez_compressed(DATA / f"{name}.npz", vertices=cage.vertices,
                            face_vertices=cage.face_vertices, face_offsets=cage.face_offsets,
                            face=f, u=u, v=v, position=ref[:, 0:3], du=ref[:, 3:6],
                            dv=ref[:, 6:9])
        print(f"{name}: {QUERIES} queries on {P} ptex faces")


if __name__ == "__main__":
    import jax

    jax.config.update("jax_enable_x64", True)
    main()
