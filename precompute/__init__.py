"""Generator of ccjax's shipped eigenbasis tables (``python -m precompute``).

It decomposes the subdivision matrix S of every configuration with
``ccjax._eigen.config`` (the same code that generates valences beyond the shipped
range at run time), writes ``ccjax/_data/eigentables_v1.npz`` and measures
every table the loader completes from that file, writing the report to
``precompute/README.md``. NumPy / SciPy only; deterministic (single-threaded
BLAS, fixed zip timestamps: the same LAPACK gives the same bytes).
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # effective when this package is imported before numpy

import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from ccjax import _eigen  # noqa: E402

from ccjax._eigen import tables as _tables

EXTENDED = (64, 100, 128, 200, 256, 360)


def generate(max_interior=_tables.MAX_SHIPPED_INTERIOR, max_boundary=_tables.MAX_SHIPPED_BOUNDARY):
    """The arrays of the table file (without format_version / checksum)."""
    arrays = {
        "max_interior": np.array(max_interior, dtype=np.int64),
        "max_boundary": np.array(max_boundary, dtype=np.int64),
        "generator": np.array(f"ccjax precompute; numpy {np.__version__}, scipy "
                              f"{scipy.__version__}, python {platform.python_version()}"),
    }
    for t in _eigen.TYPES:
        d = _eigen.type_arrays(t)
        ref = _eigen.configuration(*_eigen.TYPE_REFERENCE[t]).S12
        for kind, N, j in _all_configurations(max_interior, max_boundary):
            if _eigen.face_type(kind, N, j) == t:
                assert np.array_equal(_eigen.configuration(kind, N, j).S12, ref), (t, kind, N, j)
        arrays[f"S12_{t}_mu"] = d["mu"]
        arrays[f"S12_{t}_W1"] = d["W1"]
    for kind, top in (("interior", max_interior), ("boundary", max_boundary)):
        lo = _eigen.MIN_INTERIOR if kind == "interior" else _eigen.MIN_BOUNDARY
        for N in range(lo, top + 1):
            d = _eigen.valence_arrays(kind, N)
            for w in ("lam", "U0", "jordan"):
                arrays[_tables.key(kind, N, w)] = d[w]
    return arrays


def _all_configurations(max_interior, max_boundary):
    out = [("interior", N, 0) for N in range(_eigen.MIN_INTERIOR, max_interior + 1)]
    out += [("boundary", N, j) for N in range(_eigen.MIN_BOUNDARY, max_boundary + 1)
            for j in range(_eigen.num_faces("boundary", N))]
    return out


def measure(table, cfg, powers=60):
    """Accuracy of one table: relative |A - T J T^-1|, max_p |A^p - T J^p T^-1| / |A^p|, cond(T)."""
    A, T, Ti, J = cfg.A, table.T, table.Tinv, table.J
    e1 = np.abs(A - T @ J @ Ti).max() / np.abs(A).max()
    X, Ap, e2 = Ti.copy(), np.eye(cfg.K), 0.0
    for _ in range(powers):
        X = J @ X
        Ap = A @ Ap
        e2 = max(e2, np.abs(Ap - T @ X).max() / np.abs(Ap).max())
    return float(e1), float(e2), float(np.linalg.cond(T))


def measure_valence(kind, N, arrays, faces=None, on_the_fly=False):
    """Stats of every (or the given) face of (kind, N), completed from a table file's arrays;
    on_the_fly: generate the valence's decomposition instead (timed), as the loader does
    beyond the shipped range."""
    t0 = time.perf_counter()
    U0inv = None
    if on_the_fly:  # as the loader does: the structured route (and its U0^-1) beyond 50
        d = _eigen.valence_arrays(kind, N)
        lam, U0, jordan, U0inv = d["lam"], d["U0"], d["jordan"], d["U0inv"]
    else:
        lam, U0, jordan = (arrays[_tables.key(kind, N, w)] for w in ("lam", "U0", "jordan"))
    t_decomp = time.perf_counter() - t0
    if faces is None:
        faces = range(_eigen.num_faces(kind, N))
    rows = []
    t_tables = 0.0
    for j in faces:
        cfg = _eigen.configuration(kind, N, j)
        t1 = time.perf_counter()
        mu, W1 = arrays[f"S12_{cfg.type}_mu"], arrays[f"S12_{cfg.type}_W1"]
        table = _tables.make_table(kind, N, j, lam, U0, jordan, mu, W1, U0inv=U0inv)
        t_tables += time.perf_counter() - t1
        rows.append((j, cfg.K, table.jordan, *measure(table, cfg)))
    r = int(jordan[0]) if len(jordan) else -1
    return {"kind": kind, "N": N, "faces": list(faces), "jordan": r,
            "lambda_r": float(lam[r]) if r >= 0 else None,
            "err": max(x[3] for x in rows), "err_pow": max(x[4] for x in rows),
            "cond": max(x[5] for x in rows), "t_decomp": t_decomp,
            "t_table": t_tables / max(1, len(rows)), "K": sorted({x[1] for x in rows})}


def expected_jordan(kind, N):
    """DESIGN.md's rule: (r, lambda_r), or (-1, None) where A is diagonalisable."""
    if kind == "interior" or N % 4 == 3:
        return -1, None
    if N % 4 == 1:
        return (N - 1) // 2, 0.5
    return N, 0.25


def sweep(kind, N):
    """Decompose S alone for (kind, N): (jordan r, lambda_r, rel |S - U0 J U0^-1|, cond(U0))."""
    d = _eigen.valence_arrays(kind, N)
    S = _eigen.configuration(kind, N, 0).S
    J = _eigen.jordan_matrix(d["lam"], d["jordan"])
    err = np.abs(S - d["U0"] @ J @ np.linalg.inv(d["U0"])).max() / np.abs(S).max()
    r = int(d["jordan"][0]) if len(d["jordan"]) else -1
    return r, (float(d["lam"][r]) if r >= 0 else None), float(err), \
        float(np.linalg.cond(d["U0"])), len(d["jordan"])
