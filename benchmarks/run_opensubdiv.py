"""ccjax vs OpenSubdiv 3.5 (Debian's libosd-dev), side by side on the same machine and queries.

Build the harness first:  sh benchmarks/opensubdiv/build.sh
Run:                      .venv/bin/python benchmarks/run_opensubdiv.py
Quick run:                .venv/bin/python benchmarks/run_opensubdiv.py --sizes 10000 --rounds 2 --accuracy 100

What it does (see benchmarks/README.md, "OpenSubdiv comparison"):

1. traps: finite-difference check of OpenSubdiv's derivatives on quads and on the
   sub-faces of non-quad faces (Spot has triangles and pentagons), and the legacy
   sharp-corner option at valence-2 corners (catmark_gregory_test6);
2. throughput: for each cage and batch size, alternating rounds of the harness
   (single-threaded Far: PatchMap::FindPatch + PatchTable::EvaluateBasis + the weighted
   sum, level 10, Gregory end caps) and ccjax (Surface.evaluate with each backend, native
   and xla, float64 and float32; the same call under jax.jit with traced control points;
   jit(value_and_grad) of a sum of squares w.r.t. the control points; the stencil mode with
   new control points), the median of the rounds, compile / setup times apart;
3. accuracy vs a converged reference (benchmarks/converged_limit.py) for random points
   and points near extraordinary vertices, ccjax and OpenSubdiv at levels 2, 4, 10;
4. saves the measurements to benchmarks/opensubdiv_results.json, plots
   benchmarks/opensubdiv_throughput.png (bars for one batch size, lines for several; the
   series named as in benchmarks/README.md) and benchmarks/opensubdiv_accuracy.png, and
   writes a markdown file of all tables (benchmarks/opensubdiv_results.md).

Replot from the saved JSON without measuring: ``run_opensubdiv.py --replot``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ccjax  # noqa: E402
from ccjax import builtin_cage  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _machine import machine  # noqa: E402
from converged_limit import ConvergedLimit  # noqa: E402

HARNESS = os.path.join(HERE, "opensubdiv", "osd_eval")
SHAPES = os.path.join(HERE, "..", "..", "shared", "reference", "opensubdiv_shapes")


def faces_of(cage):
    return [list(map(int, f)) for f in cage.faces]


def write_obj(path, cage):
    with open(path, "w") as fh:
        for p in np.asarray(cage.vertices):
            fh.write(f"v {p[0]:.17g} {p[1]:.17g} {p[2]:.17g}\n")
        for f in faces_of(cage):
            fh.write("f " + " ".join(str(i + 1) for i in f) + "\n")


def write_queries(path, face, u, v):
    with open(path, "wb") as fh:
        fh.write(np.asarray(face, np.int32).tobytes())
        fh.write(np.asarray(u, np.float64).tobytes())
        fh.write(np.asarray(v, np.float64).tobytes())


def osd(obj, args):
    out = subprocess.run([HARNESS, obj] + [str(a) for a in args], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"osd_eval failed: {out.stderr}")
    return out.stdout


def osd_eval(obj, tmp, face, u, v, level=10, order=1, legacy=False):
    q = os.path.join(tmp, "q_eval.bin")
    o = os.path.join(tmp, "o_eval.bin")
    write_queries(q, face, u, v)
    osd(obj, ["--queries", q, "--out", o, "--order", order, "--level", level]
        + (["--legacy-corners"] if legacy else []))
    nd = (1, 3, 6)[order]
    return np.fromfile(o, np.float64).reshape(len(face), nd, 3)


# ------------------------------------------------------------------------------------ cages

def load_cages(which):
    cages = {}
    spot = ccjax.read_obj(builtin_cage("spot"))
    if "spot" in which:
        cages["spot"] = ("Spot", spot)
    for key, name, title in (
            ("gregory6", "catmark_gregory_test6.obj",
             "catmark_gregory_test6 (boundary EVs, valence-2 corners)"),
            ("car", "catmark_car.obj", "catmark_car, tags stripped (1,575 quads, 350 EVs)")):
        if key not in which:
            continue
        path = os.path.join(SHAPES, name)
        if os.path.exists(path):
            cages[key] = (title, ccjax.read_obj(path, ignore_tags=True))
        else:
            print(f"skipping {key}: {path} not found")
    if "spot2" in which:
        cages["spot2"] = ("Spot refined twice", ccjax.refine(spot, 2).cage)
    return cages


def ev_corners(cage):
    """[(ptex, cu, cv)]: ptex-face corners that sit on an extraordinary vertex."""
    topo = ccjax.analyse(cage)
    kind = np.asarray(topo.vertex_kind)
    ev = kind >= ccjax.VertexKind.INTERIOR_EV
    out = []
    p = 0
    for f in faces_of(cage):
        if len(f) == 4:
            for k, (cu, cv) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
                if ev[f[k]]:
                    out.append((p, cu, cv))
            p += 1
        else:
            for j in range(len(f)):
                if ev[f[j]]:
                    out.append((p, 0, 0))
                out.append((p, 1, 1))  # the centre of an n-gon, valence n != 4
                p += 1
    return out


def near_ev_queries(cage, n, rng, rmin=1e-7, rmax=0.5):
    corners = ev_corners(cage)
    pick = rng.integers(0, len(corners), n)
    r = 10.0 ** rng.uniform(np.log10(rmin), np.log10(rmax), n)
    th = rng.uniform(0.02, np.pi / 2 - 0.02, n)
    face = np.array([corners[i][0] for i in pick], np.int32)
    cu = np.array([corners[i][1] for i in pick], float)
    cv = np.array([corners[i][2] for i in pick], float)
    u = np.clip(cu + (1 - 2 * cu) * r * np.cos(th), 0, 1)
    v = np.clip(cv + (1 - 2 * cv) * r * np.sin(th), 0, 1)
    return face, u, v, r


def ngon_ptex_mask(cage):
    m = []
    for f in faces_of(cage):
        m += [False] if len(f) == 4 else [True] * len(f)
    return np.array(m)


# ------------------------------------------------------------------------------------ traps

def traps(tmp, rng, report):
    spot = ccjax.read_obj(builtin_cage("spot"))
    obj = os.path.join(tmp, "spot.obj")
    write_obj(obj, spot)
    ngon = ngon_ptex_mask(spot)
    n = 400
    face = rng.integers(0, len(ngon), n).astype(np.int32)
    u = rng.uniform(0.2, 0.8, n)
    v = rng.uniform(0.2, 0.8, n)
    h = 1e-5
    F = np.concatenate([face] * 5)
    U = np.concatenate([u, u + h, u - h, u, u])
    V = np.concatenate([v, v, v, v + h, v - h])
    R = osd_eval(obj, tmp, F, U, V, order=2).reshape(5, n, 6, 3)
    fd_u = (R[1, :, 0] - R[2, :, 0]) / (2 * h)
    fd_v = (R[3, :, 0] - R[4, :, 0]) / (2 * h)
    fd_uu = (R[1, :, 1] - R[2, :, 1]) / (2 * h)  # d(Du)/du from OpenSubdiv's own Du
    ratio_u = np.linalg.norm(R[0, :, 1], axis=1) / np.linalg.norm(fd_u, axis=1)
    ratio_v = np.linalg.norm(R[0, :, 2], axis=1) / np.linalg.norm(fd_v, axis=1)
    ratio_uu = np.linalg.norm(R[0, :, 3], axis=1) / np.linalg.norm(fd_uu, axis=1)
    # FD of positions for second derivatives: (P(u+h) - 2P + P(u-h)) / h^2 with a larger h
    h2 = 1e-3
    F2 = np.concatenate([face] * 3)
    R2 = osd_eval(obj, tmp, F2, np.concatenate([u, u + h2, u - h2]), np.concatenate([v, v, v]),
                  order=2).reshape(3, n, 6, 3)
    fd2 = (R2[1, :, 0] - 2 * R2[0, :, 0] + R2[2, :, 0]) / h2 ** 2
    ratio_uu_p = np.linalg.norm(R2[0, :, 3], axis=1) / np.linalg.norm(fd2, axis=1)
    s = ccjax.Surface(spot)
    e = s.evaluate(face, u, v, order=2)
    cc_ratio = np.linalg.norm(np.asarray(e.du), axis=1) / np.linalg.norm(fd_u, axis=1)
    lines = ["| Spot, 400 random interior points | quads | sub-faces of non-quads |", "|---|---|---|"]

    def med(a, m):
        return f"{np.median(a[m]):.4f} (min {a[m].min():.4f}, max {a[m].max():.4f})"

    for name, a in (("OpenSubdiv \\|Du\\| / \\|FD of P\\|", ratio_u),
                    ("OpenSubdiv \\|Dv\\| / \\|FD of P\\|", ratio_v),
                    ("OpenSubdiv \\|Duu\\| / \\|2nd FD of P\\|", ratio_uu_p),
                    ("OpenSubdiv \\|Duu\\| / \\|FD of its own Du\\|", ratio_uu),
                    ("ccjax \\|Du\\| / \\|FD of OpenSubdiv's P\\|", cc_ratio)):
        lines.append(f"| {name} | {med(a, ~ngon[face])} | {med(a, ngon[face])} |")
    report("### Trap 1: derivatives on the sub-faces of non-quad faces\n")
    report("\n".join(lines) + "\n")
    # legacy sharp corners
    path = os.path.join(SHAPES, "catmark_gregory_test6.obj")
    if not os.path.exists(path):
        report("(trap 2 skipped: catmark_gregory_test6.obj not found)\n")
        return
    cage = ccjax.read_obj(path, ignore_tags=True)
    topo = ccjax.analyse(cage)
    val = np.asarray(topo.vertex_valence)
    bnd = np.asarray(topo.vertex_boundary)
    obj6 = os.path.join(tmp, "g6.obj")
    write_obj(obj6, cage)
    qs = []
    p = 0
    for f in faces_of(cage):
        for k, (cu, cv) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
            if bnd[f[k]] and val[f[k]] == 2:
                qs.append((p, cu, cv, f[k]))
        p += 1
    face = np.array([q[0] for q in qs], np.int32)
    u = np.array([q[1] for q in qs], float)
    v = np.array([q[2] for q in qs], float)
    vid = [q[3] for q in qs]
    s6 = ccjax.Surface(cage)
    ref = np.asarray(s6.evaluate(face, u, v, order=0).position)
    diag = np.linalg.norm(cage.vertices.max(0) - cage.vertices.min(0))
    rows = ["| at the valence-2 corners of catmark_gregory_test6 | max distance to ccjax's limit point / bbox diag | max distance to the cage vertex / bbox diag |",
            "|---|---|---|"]
    for legacy in (True, False):
        P = osd_eval(obj6, tmp, face, u, v, order=0, legacy=legacy)[:, 0]
        rows.append(f"| OpenSubdiv, generateLegacySharpCornerPatches = {str(legacy).lower()} | "
                    f"{np.abs(P - ref).max() / diag:.2e} | "
                    f"{np.abs(P - cage.vertices[vid]).max() / diag:.2e} |")
    rows.append(f"| ccjax (edge-only rule: (prev + 4 v + next) / 6) | 0 | "
                f"{np.abs(ref - cage.vertices[vid]).max() / diag:.2e} |")
    report(f"### Trap 2: legacy sharp corner patches ({len(qs)} corner queries)\n")
    report("\n".join(rows) + "\n")


# ------------------------------------------------------------------------------------ timing

def timed(fn):
    t0 = time.perf_counter()
    r = fn()
    jax.block_until_ready(r)
    return time.perf_counter() - t0


def _backends():
    from ccjax._eval import native

    return ["native", "xla"] if native.available() else ["xla"]


def _loss(surface, X, f, u, v):
    e = surface.evaluate(f, u, v, order=1, control_points=X)
    return jnp.sum(e.position ** 2) + jnp.sum(e.du ** 2) + jnp.sum(e.dv ** 2)


# the whole LimitEvaluation (normals included), like the concrete call: returning one field
# would let XLA drop the others
_traced = jax.jit(lambda s, X, f, u, v: s.evaluate(f, u, v, order=1, control_points=X))
_vg = jax.jit(jax.value_and_grad(_loss, argnums=1))


def throughput(key, title, cage, sizes, rounds, tmp, rng, report, results):
    """Every ccjax mode and OpenSubdiv on the same queries, alternating rounds, medians."""
    obj = os.path.join(tmp, f"{key}.obj")
    write_obj(obj, cage)
    surfaces, t_surface = {}, {}
    for b in _backends():
        t0 = time.perf_counter()
        surfaces[b] = ccjax.Surface(cage, backend=b)
        t_surface[b] = time.perf_counter() - t0
    s0 = surfaces[_backends()[-1]]
    X64 = jnp.asarray(cage.vertices, jnp.float64)
    X32 = X64.astype(jnp.float32)
    rows = []
    for Q in sizes:
        face = rng.integers(0, s0.num_ptex, Q).astype(np.int32)
        u = rng.random(Q)
        v = rng.random(Q)
        fj, uj, vj = jnp.asarray(face), jnp.asarray(u), jnp.asarray(v)
        u32, v32 = uj.astype(jnp.float32), vj.astype(jnp.float32)
        qf = os.path.join(tmp, f"q_{key}_{Q}.bin")
        write_queries(qf, face, u, v)
        modes = {}
        for b, s in surfaces.items():
            modes.update({
                f"{b} f64 P": lambda s=s: s.evaluate(fj, uj, vj, order=0, control_points=X64).position,
                f"{b} f64 P+D1": lambda s=s: s.evaluate(fj, uj, vj, order=1, control_points=X64).du,
                f"{b} f32 P+D1": lambda s=s: s.evaluate(fj, u32, v32, order=1, control_points=X32).du,
                f"{b} jit traced X f64 P+D1": lambda s=s: _traced(s, X64, fj, uj, vj),
                f"{b} jit value_and_grad f64 P+D1": lambda s=s: _vg(s, X64, fj, uj, vj),
            })
        compile_s = {k: timed(fn) for k, fn in modes.items()}
        # stencil mode: fixed queries, new control points each time
        t0 = time.perf_counter()
        st = s0.limit_stencils(face, u, v, order=1)
        t_stencil_setup = time.perf_counter() - t0
        times = {k: [] for k in modes}
        times.update({"osd P": [], "osd P+D1": [], "osd points": [], "stencil P+D1": []})
        osd_info = None
        for r in range(rounds):
            osd_info = json.loads(osd(obj, ["--queries", qf, "--time", 1]))
            times["osd P"].append(osd_info["order0_s"][0])
            times["osd P+D1"].append(osd_info["order1_s"][0])
            times["osd points"].append(osd_info["setup_points_s"])
            for k, fn in modes.items():
                times[k].append(timed(fn))
            Xn = np.asarray(cage.vertices) + 1e-3 * rng.standard_normal(cage.vertices.shape)
            times["stencil P+D1"].append(timed(lambda: st.apply(Xn)["dv"]))
        med = {k: statistics.median(t) for k, t in times.items() if t}
        osd_rate = Q / med["osd P+D1"]
        osd_rate0 = Q / med["osd P"]
        osd_new_pts = Q / (med["osd P+D1"] + med["osd points"])
        res = dict(Q=Q, med=med, rounds=rounds, compile={k: compile_s[k] - med[k] for k in modes},
                   osd_setup=osd_info["setup_topology_s"], stencil_setup=t_stencil_setup)
        results.setdefault(key, []).append(res)
        for k in modes:
            ref_rate = osd_rate0 if k.endswith(" P") else osd_rate
            note = f"compile {max(res['compile'][k], 0):.2f} s"
            if "traced" in k or "value_and_grad" in k:
                conc = med[k.split()[0] + " f64 P+D1"]
                note += f"; {med[k] / conc:.2f}x the concrete call"
            rows.append(f"| {Q:,} | ccjax {k} | {Q / med[k] / 1e6:.2f} | {Q / med[k] / ref_rate:.2f}x | "
                        f"{note} |")
        rows.append(f"| {Q:,} | OpenSubdiv P | {osd_rate0 / 1e6:.2f} | 1 | setup "
                    f"{osd_info['setup_topology_s']:.3f} s |")
        rows.append(f"| {Q:,} | OpenSubdiv P+D1 | {osd_rate / 1e6:.2f} | 1 | |")
        rows.append(f"| {Q:,} | ccjax stencils P+D1 (new X) | {Q / med['stencil P+D1'] / 1e6:.2f} | "
                    f"{osd_new_pts and Q / med['stencil P+D1'] / osd_new_pts:.2f}x OpenSubdiv's new X | "
                    f"setup {t_stencil_setup:.2f} s |")
        rows.append(f"| {Q:,} | OpenSubdiv new X: refine + local points + P+D1 | {osd_new_pts / 1e6:.2f} | 1 | "
                    f"refine + local points {med['osd points'] * 1e3:.2f} ms |")
        print(f"[{key} Q={Q}] " + ", ".join(f"{k} {Q / m / 1e6:.2f} M/s" for k, m in med.items()
                                            if k != "osd points"), flush=True)
    setup = ", ".join(f"{b} {t:.2f} s" for b, t in t_surface.items())
    report(f"### {title}: {cage.num_faces} faces, {s0.num_ptex} ptex faces; ccjax Surface() {setup}\n")
    report("| queries | evaluator | M points/s | vs OpenSubdiv (same queries, same run) | notes |\n"
           "|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


# ------------------------------------------------------------------------------------ accuracy

def accuracy(key, title, cage, n, tmp, rng, report, acc_data):
    obj = os.path.join(tmp, f"{key}_acc.obj")
    write_obj(obj, cage)
    s = ccjax.Surface(cage)
    ref = ConvergedLimit(cage.vertices, faces_of(cage))
    diag = np.linalg.norm(cage.vertices.max(0) - cage.vertices.min(0))
    ngon = ngon_ptex_mask(cage)
    fr = rng.integers(0, s.num_ptex, n).astype(np.int32)
    ur, vr = rng.random(n), rng.random(n)
    fn_, un, vn, rn = near_ev_queries(cage, n, rng)
    face = np.concatenate([fr, fn_])
    u = np.concatenate([ur, un])
    v = np.concatenate([vr, vn])
    dist = np.concatenate([np.full(n, np.nan), rn])
    t0 = time.perf_counter()
    P, Du, Dv, steps = ref.evaluate_many(face, u, v)
    t_ref = time.perf_counter() - t0
    e = s.evaluate(face, u, v, order=1)
    evals = {"ccjax": np.stack([np.asarray(e.position), np.asarray(e.du), np.asarray(e.dv)], 1)}
    for lev in (2, 4, 10):
        evals[f"OpenSubdiv level {lev}"] = osd_eval(obj, tmp, face, u, v, level=lev, order=1)
        c = evals[f"OpenSubdiv level {lev}"].copy()
        c[ngon[face], 1:] *= 0.5
        evals[f"OpenSubdiv level {lev}, D halved on n-gon sub-faces"] = c
    dnorm = np.maximum(np.linalg.norm(Du, axis=1), np.linalg.norm(Dv, axis=1))
    sets = {"random": np.arange(n), "within 1e-3 of an EV": n + np.flatnonzero(rn <= 1e-3)}
    rows = []
    for name, ev in evals.items():
        perr = np.linalg.norm(ev[:, 0] - P, axis=1) / diag
        derr = np.maximum(np.linalg.norm(ev[:, 1] - Du, axis=1), np.linalg.norm(ev[:, 2] - Dv, axis=1))
        valid = dnorm > 1e-8 * np.median(dnorm)
        derr = np.where(valid, derr / np.maximum(dnorm, 1e-300), np.nan)
        acc_data.setdefault(key, {})[name] = (dist, perr, derr)
        cells = []
        for sname, idx in sets.items():
            cells += [f"{np.max(perr[idx]):.1e}", f"{np.nanmax(derr[idx]):.1e}"]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    report(f"### {title}: {n} random points, {len(sets['within 1e-3 of an EV'])} points within 1e-3 "
           f"(parametric) of an extraordinary vertex (reference: {t_ref:.1f} s, up to {steps.max()} local "
           f"refinement steps)\n")
    report("| evaluator | random: position / bbox diag | random: first derivatives, relative | near EV: "
           "position / bbox diag | near EV: first derivatives, relative |\n|---|---|---|---|---|\n"
           + "\n".join(rows) + "\n")


# ------------------------------------------------------------------------------------ plots

# the series of the throughput plot, in the words of benchmarks/README.md ("The engine"):
# native = the C++ kernel through jax.ffi, xla = the pure-JAX kernel (README "Backends")
SERIES = (
    ("osd P+D1", "OpenSubdiv Far, single-threaded: P+D1", "k"),
    ("osd P", "OpenSubdiv Far, single-threaded: P", "0.45"),
    ("native f64 P+D1", "native Surface.evaluate, f64 P+D1", "tab:blue"),
    ("native f64 P", "native Surface.evaluate, f64 P", "lightsteelblue"),
    ("native f32 P+D1", "native Surface.evaluate, f32 P+D1", "tab:cyan"),
    ("xla f64 P+D1", "xla Surface.evaluate, f64 P+D1", "tab:red"),
    ("native jit traced X f64 P+D1", "native, jit with traced X, f64 P+D1", "tab:purple"),
    ("xla jit traced X f64 P+D1", "xla, jit with traced X, f64 P+D1", "plum"),
    ("native jit value_and_grad f64 P+D1", "native jit(value_and_grad) w.r.t. X, f64", "tab:brown"),
    ("xla jit value_and_grad f64 P+D1", "xla jit(value_and_grad) w.r.t. X, f64", "burlywood"),
    ("stencil P+D1", "stencils, new X (LimitStencils.apply), P+D1", "tab:green"),
)

SAVED = os.path.join(HERE, "opensubdiv_results.json")
ACC_SERIES = (("ccjax", "b"), ("OpenSubdiv level 2", "tab:orange"),
              ("OpenSubdiv level 4", "tab:green"), ("OpenSubdiv level 10", "k"))


def save_results(path, results, acc_data, titles, header):
    """The measurements behind the plots, as JSON (``--replot`` redraws from it)."""
    def arr(a):  # 4 significant digits are plenty for a log-log scatter plot
        return [None if not np.isfinite(x) else float(f"{x:.4g}") for x in np.asarray(a, float)]

    acc = {k: {name: [arr(a) for a in d[name]] for name, _ in ACC_SERIES if name in d}
           for k, d in acc_data.items()}
    with open(path, "w") as fh:
        fh.write("{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(v)}" for k, v in (
            ("header", header), ("titles", titles), ("throughput", results),
            ("accuracy_note", "per cage and evaluator: [parametric distance to the EV (null: "
                              "random point), position error / bbox diag, first-derivative "
                              "error, relative]"),
            ("accuracy", acc))) + "\n}\n")


def load_results(path):
    with open(path) as fh:
        d = json.load(fh)
    acc = {k: {name: tuple(np.array([np.nan if x is None else x for x in a]) for a in v)
               for name, v in dd.items()} for k, dd in d["accuracy"].items()}
    return d["throughput"], acc, d["titles"], d["header"]


def _wrap(text, fig):
    import textwrap

    return textwrap.fill(text, int(fig.get_figwidth() * 17))


def plots(results, acc_data, titles, header=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if results:
        keys = list(results)
        one_size = all(len(results[k]) == 1 for k in keys)
        if one_size:
            # one batch size: bars of the rate, with the ratio to OpenSubdiv in the same run
            fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys) + 2.6, 5.2),
                                     sharey=True, squeeze=False)
            for ax, key in zip(axes[0], keys):
                r = results[key][0]
                Q, med = r["Q"], r["med"]
                rows = [(label, c, Q / med[k] / 1e6, k) for k, label, c in SERIES if k in med]
                y = np.arange(len(rows))[::-1]
                ax.barh(y, [x[2] for x in rows], color=[x[1] for x in rows])
                ref = {"P": Q / med["osd P"] / 1e6, "P+D1": Q / med["osd P+D1"] / 1e6}
                xmax = max(x[2] for x in rows)
                for yy, (label, c, rate, k) in zip(y, rows):
                    if k.startswith("osd"):
                        txt = f"{rate:.2f}"
                    elif k.startswith("stencil"):
                        new_x = Q / (med["osd P+D1"] + med["osd points"]) / 1e6
                        txt = f"{rate:.2f} ({rate / new_x:.2f}x OpenSubdiv new X)"
                    elif "jit" in k:  # as in the README: against the concrete call
                        conc = med[k.split()[0] + " f64 P+D1"]
                        txt = f"{rate:.2f} (time {med[k] / conc:.2f}x the concrete call's)"
                    else:
                        txt = f"{rate:.2f} ({rate / ref['P' if k.endswith(' P') else 'P+D1']:.2f}x)"
                    ax.text(rate + 0.01 * xmax, yy, txt, va="center", fontsize=7)
                ax.set_yticks(y, [x[0] for x in rows], fontsize=8)
                ax.set_xlim(0, 1.45 * xmax)
                ax.set_xlabel(f"million points / s ({Q:,} random queries, median of "
                              f"{r.get('rounds', '?')} rounds)", fontsize=8)
                ax.set_title(titles[key], fontsize=9)
                ax.grid(True, axis="x", alpha=0.3)
            fig.suptitle("Throughput vs OpenSubdiv (in brackets: ccjax / OpenSubdiv, same queries, "
                         "same run)\nP = positions, D1 = first derivatives; native = C++ kernel "
                         "through jax.ffi, xla = pure-JAX kernel", fontsize=9)
            if header:
                fig.text(0.5, 0.005, _wrap(header, fig), ha="center", fontsize=7, color="0.35")
            fig.tight_layout(rect=(0, 0.05, 1, 0.93))
        else:
            fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 4.4), squeeze=False)
            for ax, key in zip(axes[0], keys):
                rs = results[key]
                Qs = [r["Q"] for r in rs]
                for k, label, c in SERIES:
                    if k not in rs[0]["med"]:
                        continue
                    ls = "--" if k.startswith("osd") and k.endswith(" P") else "-"
                    ax.plot(Qs, [r["Q"] / r["med"][k] / 1e6 for r in rs], ls, marker="o",
                            color=c, label=label)
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_xlabel("queries per batch")
                ax.set_ylabel("million points / s")
                ax.set_title(titles[key], fontsize=9)
                ax.grid(True, which="both", alpha=0.3)
            axes[0][0].legend(fontsize=6)
            if header:
                fig.text(0.5, 0.005, _wrap(header, fig), ha="center", fontsize=7, color="0.35")
            fig.tight_layout(rect=(0, 0.03, 1, 1))
        fig.savefig(os.path.join(HERE, "opensubdiv_throughput.png"), dpi=100)
        plt.close(fig)
    if acc_data:
        keys = list(acc_data)
        fig, axes = plt.subplots(2, len(keys), figsize=(4.6 * len(keys), 7.4), squeeze=False)
        for col, key in enumerate(keys):
            for row, (what, idx) in enumerate((
                    ("position error / bounding-box diagonal", 1),
                    ("first-derivative error, relative:\nmax |D - D_ref| / max |D_ref|", 2))):
                ax = axes[row][col]
                for name, style in ACC_SERIES:
                    dist, *errs = acc_data[key][name]
                    err = np.asarray(errs[idx - 1], float)
                    dist = np.asarray(dist, float)
                    m = np.isfinite(dist) & np.isfinite(err)
                    ax.scatter(dist[m], np.maximum(err[m], 1e-18), s=4, color=style, label=name,
                               alpha=0.6)
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_xlabel("parametric distance to the extraordinary vertex", fontsize=9)
                ax.set_ylabel(what, fontsize=9)
                ax.set_title(titles[key], fontsize=9)
                ax.grid(True, which="major", alpha=0.3)
        axes[0][0].legend(fontsize=7, markerscale=3)
        fig.suptitle("Error against the converged limit (benchmarks/converged_limit.py)\n"
                     "points near extraordinary vertices; errors below 1e-18 drawn at 1e-18",
                     fontsize=9)
        if header:
            fig.text(0.5, 0.005, _wrap(header, fig), ha="center", fontsize=7, color="0.35")
        fig.tight_layout(rect=(0, 0.04, 1, 0.95))
        fig.savefig(os.path.join(HERE, "opensubdiv_accuracy.png"), dpi=90)
        plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cages", nargs="+", default=["car", "spot", "spot2", "gregory6"])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--accuracy", type=int, default=400, help="points per set (0: skip)")
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--no-traps", action="store_true")
    ap.add_argument("--out", default=os.path.join(HERE, "opensubdiv_results.md"))
    ap.add_argument("--json", default=SAVED, help="where the measurements are saved")
    ap.add_argument("--replot", action="store_true",
                    help="redraw the two figures from the saved JSON, measure nothing")
    args = ap.parse_args()
    if args.replot:
        results, acc_data, titles, header = load_results(args.json)
        plots(results, acc_data, titles, header)
        print(f"replotted from {args.json}")
        return
    if not os.path.exists(HARNESS):
        sys.exit(f"{HARNESS} is missing: run  sh benchmarks/opensubdiv/build.sh")
    lines = []

    def report(text):
        print(text, flush=True)
        lines.append(text)

    where = f"{machine()}, OpenSubdiv 3.5.0 (Debian libosd-dev)"
    report(f"Machine: {where}\n")
    report(f"Command: `{' '.join(['python'] + sys.argv)}`\n")
    rng = np.random.default_rng(0)
    cages = load_cages(args.cages)
    titles = {k: t for k, (t, _) in cages.items()}
    results, acc_data = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_traps:
            traps(tmp, rng, report)
        if not args.no_throughput:
            report("## Throughput (median of alternating rounds; P = positions, P+D1 = positions and "
                   "first derivatives)\n")
            for key, (title, cage) in cages.items():
                throughput(key, title, cage, args.sizes, args.rounds, tmp, rng, report, results)
        if args.accuracy:
            report("## Accuracy vs the converged limit (max over the points)\n")
            for key, (title, cage) in cages.items():
                accuracy(key, title, cage, args.accuracy, tmp, rng, report, acc_data)
    header = (f"{where}; {time.strftime('%Y-%m-%d')}; "
              f"python benchmarks/run_opensubdiv.py {' '.join(sys.argv[1:])}")
    save_results(args.json, results, acc_data, titles, header)
    plots(results, acc_data, titles, header)
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
