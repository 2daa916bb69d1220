"""ccjax against OpenSubdiv on every tagged regression shape (issue 16).

    python benchmarks/survey_shapes.py [NAME ...] [--as-written]

For each OBJ of ``../shared/reference/opensubdiv_shapes`` with ``t`` tag lines: ``Surface``
setup time, leaves and plan depth, and the largest difference from OpenSubdiv
(``benchmarks/opensubdiv/osd_eval``, adaptive level 10; build it with
``sh benchmarks/opensubdiv/build.sh``) at 2,000 seeded random queries kept 0.02 from the ptex
edges: positions relative to the bounding-box diagonal, first derivatives relative to their
largest value (OpenSubdiv 3.5's derivatives on the sub-faces of non-quad faces are 2x too
large: undone). The sharpness is rounded to float32 first, as OpenSubdiv stores it, unless
``--as-written``. Cages ccjax refuses are listed with the reason.
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHAPES = ROOT.parent / "shared" / "reference" / "opensubdiv_shapes"
HARNESS = ROOT / "benchmarks" / "opensubdiv" / "osd_eval"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*")
    p.add_argument("--as-written", action="store_true")
    p.add_argument("--queries", type=int, default=2000)
    args = p.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import ccjax

    names = args.names or sorted(q.stem for q in SHAPES.glob("*.obj"))
    for name in names:
        path = SHAPES / f"{name}.obj"
        if "\nt " not in path.read_text():
            continue
        try:
            cage = ccjax.read_obj(path)
            if not args.as_written:
                t = cage.tags
                f32 = lambda x: np.asarray(x, np.float32).astype(np.float64)  # noqa: E731
                cage = cage.with_tags(crease_sharpness=f32(t.crease_sharpness),
                                      corner_sharpness=f32(t.corner_sharpness))
            t0 = time.perf_counter()
            s = ccjax.Surface(cage)
            setup = time.perf_counter() - t0
        except ccjax.CageError as exc:
            print(f"{name}: refused: {str(exc)[:140]}", flush=True)
            continue
        rng = np.random.default_rng(2)
        n = args.queries
        f = rng.integers(0, s.num_ptex, n)
        u, v = 0.02 + 0.96 * rng.random(n), 0.02 + 0.96 * rng.random(n)
        ok = ~s.hole_ptex[f]
        f, u, v = f[ok], u[ok], v[ok]
        with tempfile.TemporaryDirectory() as tmp:
            obj, q, out = (str(Path(tmp) / k) for k in ("c.obj", "q.txt", "o.txt"))
            ccjax.write_obj(obj, cage)
            np.savetxt(q, np.c_[f, u, v], fmt=["%d", "%.17g", "%.17g"])
            cmd = [str(HARNESS), obj, "--queries", q, "--out", out, "--order", "1"]
            if cage.tags.boundary == "edge_and_corner":
                cmd.append("--edge-and-corner")
            subprocess.run(cmd, check=True, capture_output=True)
            ref = np.loadtxt(out)[:, 3:]
        e = s.evaluate(f, u, v, order=1)
        topo = s.topology
        ref[:, 3:9] *= np.where(topo.face_sizes[topo.ptex_face[f]] != 4, 0.5, 1.0)[:, None]
        diag = np.linalg.norm(np.ptp(cage.vertices, axis=0))
        dp = np.abs(np.asarray(e.position) - ref[:, :3]).max() / diag
        got = np.concatenate([np.asarray(e.du), np.asarray(e.dv)], axis=1)
        dd = np.abs(got - ref[:, 3:9]).max() / np.abs(ref[:, 3:9]).max()
        print(f"{name}: setup {setup:.1f} s, {len(s.plan.leaves)} leaves, depth {s.plan.depth}; "
              f"positions {dp:.1e}, derivatives {dd:.1e}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
