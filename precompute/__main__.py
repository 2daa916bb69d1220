"""python -m precompute [--max-interior 50] [--max-boundary 50] [--beyond 100] [--extended ...]

Regenerates ccjax/_data/eigentables_v1.npz and writes precompute/README.md.
"""

import argparse
import os
import sys
import time

from . import EXTENDED, expected_jordan, generate, measure_valence, sweep  # BLAS threads first

import numpy as np  # noqa: E402

from ccjax import _eigen  # noqa: E402

from ccjax._eigen import tables as _tables

HERE = os.path.dirname(os.path.abspath(__file__))


def _fmt_row(s, extra=""):
    r = "-" if s["jordan"] < 0 else f"{s['jordan']} ({s['lambda_r']:g})"
    nf = len(s["faces"])
    ks = "/".join(str(k) for k in s["K"])
    return (f"| {s['kind']} | {s['N']} | {nf} | {ks} | {r} | {s['err']:.1e} | "
            f"{s['err_pow']:.1e} | {s['cond']:.1e} |{extra}")


HEADER = ("| kind | N | faces | K | Jordan r (lambda_r) | max rel. abs(A - T J T^-1) | "
          "max_p<=60 rel. abs(A^p - T J^p T^-1) | max cond(T) |")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m precompute", description=__doc__)
    ap.add_argument("--max-interior", type=int, default=_tables.MAX_SHIPPED_INTERIOR)
    ap.add_argument("--max-boundary", type=int, default=_tables.MAX_SHIPPED_BOUNDARY)
    ap.add_argument("--beyond", type=int, default=100,
                    help="also measure on-the-fly tables up to this valence (all faces)")
    ap.add_argument("--extended", type=int, nargs="*", default=list(EXTENDED),
                    help="valences measured on the fly on a few faces, with timings")
    ap.add_argument("--sweep-to", type=int, default=0,
                    help="also decompose S alone for every valence beyond --beyond up to this "
                         "one, checking the Jordan pattern (about 100 s for 360)")
    ap.add_argument("--out", default=_tables.TABLE_FILE)
    ap.add_argument("--report", default=os.path.join(HERE, "README.md"))
    args = ap.parse_args(argv)
    if (args.max_interior, args.max_boundary) != (_tables.MAX_SHIPPED_INTERIOR,
                                                  _tables.MAX_SHIPPED_BOUNDARY):
        print("note: ccjax._eigen.tables.MAX_SHIPPED_* must be changed to match", file=sys.stderr)

    t0 = time.perf_counter()
    arrays = generate(args.max_interior, args.max_boundary)
    t_gen = time.perf_counter() - t0
    checksum = _tables.write_table_file(args.out, arrays)
    size = os.path.getsize(args.out)
    print(f"wrote {args.out}: {size / 1e6:.2f} MB, sha256 {checksum} ({t_gen:.1f} s)")
    arrays = _tables.read_table_file(args.out)  # measure exactly what the loader will see
    raw = sum(a.nbytes for a in arrays.values())

    shipped = []
    for kind, top in (("interior", args.max_interior), ("boundary", args.max_boundary)):
        lo = _eigen.MIN_INTERIOR if kind == "interior" else _eigen.MIN_BOUNDARY
        for N in range(lo, top + 1):
            shipped.append(measure_valence(kind, N, arrays))
            _eigen.configuration.cache_clear()
    t_ship = time.perf_counter() - t0
    print(f"measured shipped tables ({t_ship:.1f} s)")

    beyond = []
    for kind, top in (("interior", args.max_interior), ("boundary", args.max_boundary)):
        for N in range(top + 1, args.beyond + 1):
            beyond.append(measure_valence(kind, N, arrays, on_the_fly=True))
            _eigen.configuration.cache_clear()
    print(f"measured on-the-fly tables to {args.beyond} ({time.perf_counter() - t0:.1f} s)")

    ext = []
    for N in args.extended:
        for kind in ("interior", "boundary"):
            nf = _eigen.num_faces(kind, N)
            faces = sorted({0, min(1, nf - 1), nf // 2, nf - 1})
            ext.append(measure_valence(kind, N, arrays, faces=faces, on_the_fly=True))
            _eigen.configuration.cache_clear()
            _eigen._mesh.cache_clear()
    swept = []
    for N in range(args.beyond + 1, args.sweep_to + 1):
        for kind in ("interior", "boundary"):
            swept.append((kind, N) + sweep(kind, N))
            _eigen.configuration.cache_clear()
        _eigen._mesh.cache_clear()
    t_all = time.perf_counter() - t0
    print(f"done ({t_all:.1f} s)")

    for s in shipped + beyond + ext:
        assert (s["jordan"], s["lambda_r"]) == expected_jordan(s["kind"], s["N"]), s
    for kind, N, r, lam, _, _, nblocks in swept:
        assert (r, lam) == expected_jordan(kind, N) and nblocks <= 1, (kind, N, r, lam)
    write_report(args, shipped, beyond, ext, size, raw, checksum, t_gen, t_all, swept)
    print(f"wrote {args.report}")


def _summary(stats):
    return (max(s["err"] for s in stats), max(s["err_pow"] for s in stats),
            max(s["cond"] for s in stats))


def write_report(args, shipped, beyond, ext, size, raw, checksum, t_gen, t_all, swept):
    si = [s for s in shipped if s["kind"] == "interior"]
    sb = [s for s in shipped if s["kind"] == "boundary"]
    lines = [
        "# precompute: the eigenbasis tables",
        "",
        "`python -m precompute` (from the repository root) regenerates the shipped file",
        f"`ccjax/_data/eigentables_v{_tables.FORMAT_VERSION}.npz` and this report. "
        "This file is generated; edit the",
        "template in `precompute/__main__.py`.",
        "",
        "## What is generated",
        "",
        "For every configuration (interior valence N = 3.."
        f"{args.max_interior}, K = 2N + 8; boundary valence N = 2..{args.max_boundary} with its",
        "floor(N/2) distinct face indices: f0 K = 2N + 6, inner faces K = 2N + 7, the corner",
        "N = 2 K = 9) `ccjax._eigen.config` builds a canonical local mesh (N or N - 1 sectors of 3 x 3",
        "quads glued around the vertex), applies one Catmull-Clark step with `ccjax.refine`",
        "(edge-only boundary rule) and reads off A, Abar and the picking matrices P_k",
        "(phantom rows 2 p_b - p_i across the boundary), asserting that the rows read have",
        "no weight outside the configuration. Nothing is typed by hand. Then",
        "",
        "* S = U0 Lambda U0^-1 by `numpy.linalg.eig`, sorted decreasing, made real;",
        "  a repeated semisimple eigenvalue gets an orthonormal basis of its eigenspace; a pair",
        "  with one eigenvector (boundary N != 3 mod 4) gets the SVD null vector v_r of",
        "  S - lambda_r I and w = pinv(S - lambda_r I) v_r, J[r, r+1] = 1; the eigenvalue-1",
        "  eigenvector is exactly all ones;",
        "* S12 = W1 Delta W1^-1 once per configuration type (interior, f0, inner, corner:",
        "  S12 is checked identical over all valences);",
        "* on load, `ccjax._eigen.decompose.complete` solves (S12 - lambda_i I) u_i = -S11 U0_i",
        "  (+ u_(i-1) for the generalised column) for U1, with the pseudo-inverse where",
        "  lambda_i is also an eigenvalue of S12 (1/8 for odd boundary valences, 1/8 and 1/16",
        "  at interior N = 4, ...; the residual is checked, so an inconsistent system raises),",
        "  forms the blocks of T^-1 (U0^-1, the lower-left -W1^-1 U1 U0^-1, W1^-1) and",
        "  G_k = P_k Abar T, and sorts all of A's eigenvalues decreasingly.",
        "",
        "Sharp configurations (issue 16: darts, `dart` N >= 3 with the sharp ray k = 0..N-1;",
        "corners with a sector of N - 1 >= 2 faces, `corner` with the face j = 0..N-2; sharp",
        "vertices without sharp edges, `cone`) are not shipped: the canonical mesh gets the tags",
        "(the ray infinitely sharp out to the mesh's edge, or v0 an infinitely sharp vertex), and",
        "`ccjax._eigen.tables.sharp_table` decomposes S and S12 densely on first use",
        "(`decompose.sharp_arrays`, cached per process). Without rotational symmetry, S has a",
        "complex pair at darts of valence >= 6 (a real rotation block rho [[cos, sin], [-sin,",
        "cos]] in J; `EigenTable.rotation`, `angle`) and, at corners of sectors with an even",
        "number of faces, a 2 x 2 Jordan block at 1/2 beside a semisimple copy (the chain from",
        "null((S - I/2)^2)). `tests/test_sharp_tables.py` checks |A - T J T^-1| <= 1e-13 and",
        "|A^p - T J^p T^-1| <= 1e-12 (p <= 60) to valence 10 (every k, j) and at 30, 31 and 40.",
        "",
        "## Shipped file",
        "",
        f"* size {size / 1e6:.2f} MB on disk (zip-deflated .npy; {raw / 1e6:.2f} MB of arrays),"
        f" sha256 of the arrays `{checksum}`;",
        "* content: per valence the eig output only (eigenvalues of S, U0, the Jordan index),",
        "  per configuration type S12's decomposition; everything else (A, Abar, P_k from the",
        "  rules, U1, T^-1's blocks, G) is completed when a table is first used, with the same",
        "  code that generates valences beyond the shipped range. That keeps the file small",
        "  (shipping T^-1's per-face blocks as well would take ~5.3 MB, G ~16 MB) and exact:",
        "  T is never recovered by inverting a stored T^-1, which would cost an order of",
        "  magnitude in |A - T J T^-1| at N = 50 (3e-14 instead of 3e-15) and more at N = 100.",
        "  The layout is in the docstring of `ccjax/_eigen/tables.py`.",
        f"* generation of the shipped decompositions: {t_gen:.1f} s; the whole run with all the",
        f"  measurements below: {t_all:.0f} s (single-threaded BLAS, "
        f"{os.cpu_count()} CPUs here).",
        "",
        "## Accuracy",
        "",
        "All errors are max-abs entry errors relative to the max-abs entry of A (resp. A^p;",
        "max |A^p| >= 2/3 for every p, so relative and absolute agree within 1.5x). cond(T) is",
        "the 2-norm condition number of the assembled T (max over the faces of a valence).",
        "",
        "| range | max rel. abs(A - T J T^-1) | max_p<=60 rel. abs(A^p - T J^p T^-1) "
        "| max cond(T) |",
        "|---|---|---|---|",
    ]
    for name, stats in ((f"shipped interior 3..{args.max_interior}", si),
                        (f"shipped boundary 2..{args.max_boundary}", sb),
                        (f"on the fly interior {args.max_interior + 1}..{args.beyond}",
                         [s for s in beyond if s["kind"] == "interior"]),
                        (f"on the fly boundary {args.max_boundary + 1}..{args.beyond}",
                         [s for s in beyond if s["kind"] == "boundary"])):
        if stats:
            e1, e2, c = _summary(stats)
            lines.append(f"| {name} | {e1:.1e} | {e2:.1e} | {c:.1e} |")
    lines += [
        "",
        "Jordan blocks (zero-based r, eigenvalues of S sorted decreasingly, which is also r in",
        "the table's global order): boundary N = 0 or 2 mod 4: r = N, lambda_r = 1/4 (N = 2",
        "included: r = 2); N = 1 mod 4: r = (N-1)/2, lambda_r = 1/2; N = 3 mod 4 and every",
        "interior valence: diagonalisable. This run checked the rule (and that there is",
        f"never more than one block) for every valence up to "
        f"{max([args.beyond] + [x[1] for x in swept] + list(args.extended))}"
        + (f" (every valence to {args.sweep_to})." if swept else "."),
        "",
        "### High valences generated on the fly (a few faces each: 0, 1, middle, last)",
        "",
        f"Beyond valence {_eigen.DENSE_MAX} (the shipped range) S is decomposed by the structured",
        "route of `ccjax._eigen.structured` (block-circulant DFT modes at interior vertices, sine modes",
        "and the exact Jordan pair at boundary vertices; O(N^2)), not by `numpy.linalg.eig`;",
        "the on-the-fly rows here and below are that route. Valences 200, 500 and 1000, with",
        "the dense route timed for comparison: `precompute/HIGH_VALENCES.md`",
        "(`python -m precompute.high`).",
        "",
        "| kind | N | faces | K | Jordan r (lambda_r) | max rel. abs(A - T J T^-1) | "
        "max_p<=60 rel. abs(A^p - T J^p T^-1) | max cond(T) | decomposition (s) | "
        "table per face (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in ext:
        lines.append(_fmt_row(s, f" {s['t_decomp']:.2f} | {s['t_table']:.2f} |"))
    if swept:
        e = max(x[4] for x in swept)
        c = max(x[5] for x in swept)
        lines += ["", f"Valences {args.beyond + 1}..{args.sweep_to}, S alone (both kinds): the "
                  f"Jordan rule holds for every one; max rel. abs(S - U0 J U0^-1) = {e:.1e}, "
                  f"max cond(U0) = {c:.1e}."]
    lines += ["", "### Every valence", "", HEADER, "|---|---|---|---|---|---|---|---|"]
    for s in shipped + beyond:
        lines.append(_fmt_row(s))
    lines.append("")
    with open(args.report, "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    main()
