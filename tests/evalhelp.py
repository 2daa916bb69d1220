"""Helpers for the evaluation tests (the cages and cached Surfaces are in ``corpus``): the brute-force
refinement oracle turned into (ptex, u, v) -> exact values in the coarse ptex frame.

Everything reference-side goes through ``oracle`` (plain Catmull-Clark, B-spline patches,
limit masks); nothing here reads ccjax's own patch plan or tables.
"""

from __future__ import annotations

import dataclasses
import functools
from collections import defaultdict

import numpy as np

import oracle
from corpus import case, surface, topology

FIELDS = ("position", "du", "dv", "duu", "duv", "dvv")
DERIVS = FIELDS[1:]
BUCKETS = (256, 1024, 2048, 4096, 8192, 16384)


def bbox_diag(X):
    X = np.asarray(X, dtype=np.float64)
    return float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))


def ptex_offsets(faces):
    """Ptex offsets straight from the face sizes (quads 1, n-gons n)."""
    return np.concatenate([[0], np.cumsum([1 if len(f) == 4 else len(f) for f in faces])]).astype(int)


# --------------------------------------------------------------------------- evaluation

def pad_queries(face, u, v, buckets=BUCKETS):
    """Pad a query batch to a bucket size (repeating the query (0, 0.5, 0.5)) so that the
    jitted kernel sees few distinct shapes. Returns (face, u, v, Q_real)."""
    face = np.asarray(face, dtype=np.int64)
    Q = face.size
    size = next((b for b in buckets if b >= Q), None)
    if size is None:
        size = -(-Q // buckets[-1]) * buckets[-1]
    pad = size - Q
    return (np.concatenate([face, np.zeros(pad, np.int64)]),
            np.concatenate([np.asarray(u, np.float64), np.full(pad, 0.5)]),
            np.concatenate([np.asarray(v, np.float64), np.full(pad, 0.5)]), Q)


_SIZES_SEEN = defaultdict(set)


def evaluate_np(surf, face, u, v, order=2, control_points=None, pad=True):
    """surface.evaluate as a dict of NumPy arrays (padded to a bucket size, then cut back; a
    size this surface was already called with is preferred, so its compiled kernel is reused)."""
    if pad:
        Q = len(face)
        seen = sorted(b for b in _SIZES_SEEN[(id(surf), order)] if b >= Q)
        f, uu, vv, Q = pad_queries(face, u, v, buckets=(seen[0],) if seen else BUCKETS)
        _SIZES_SEEN[(id(surf), order)].add(len(f))
    else:
        f, uu, vv, Q = face, u, v, len(face)
    out = surf.evaluate(f, uu, vv, order=order, control_points=control_points)
    res = {}
    for name in FIELDS + ("normal",):
        val = getattr(out, name, None)
        if val is not None:
            res[name] = np.asarray(val)[:Q]
    return res


@functools.lru_cache(maxsize=None)
def vertex_corner_queries(name):
    """(ptex, u, v, expected position, vertex id or -1 - face id for an n-gon centre)."""
    c = case(name)
    X, F = np.asarray(c.vertices, dtype=np.float64), oracle.as_faces(c.faces)
    lp = oracle.limit_points(X, F)
    X1, F1 = oracle.catmull_clark(X, F)
    lp1 = oracle.limit_points(X1, F1)          # face point fi of the refined cage = centre of face fi
    off = ptex_offsets(F)
    corner_uv = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    P, U, V, E, who = [], [], [], [], []
    for fi, f in enumerate(F):
        n = len(f)
        for j, vid in enumerate(f):
            if n == 4:
                P.append(off[fi]), U.append(corner_uv[j][0]), V.append(corner_uv[j][1])
            else:
                P.append(off[fi] + j), U.append(0.0), V.append(0.0)
            E.append(lp[vid]), who.append(vid)
        if n != 4:
            for j in range(n):
                P.append(off[fi] + j), U.append(1.0), V.append(1.0)
                E.append(lp1[fi]), who.append(-1 - fi)
    return np.array(P), np.array(U), np.array(V), np.array(E), np.array(who)


# --------------------------------------------------------------------------- the oracle side

@dataclasses.dataclass
class FineMesh:
    """A refined mesh (possibly cropped) with the coarse ptex domain of every face."""
    X: np.ndarray
    F: list
    ptex: np.ndarray          # (nf,) coarse ptex id
    D: np.ndarray             # (nf, 4, 2) corners in the coarse ptex (u, v) domain
    level: int
    targets: list = dataclasses.field(default_factory=list)   # vertex ids of tracked EVs

    @functools.cached_property
    def vertex_faces(self):
        vf = defaultdict(list)
        for fi, f in enumerate(self.F):
            for i in f:
                vf[i].append(fi)
        return vf

    def local_faces(self, fi):
        """The face and every face sharing a vertex with it (enough for regular_patch_points)."""
        s = set()
        for c in self.F[fi]:
            s.update(self.vertex_faces[c])
        s.discard(fi)
        return [fi] + sorted(s)

    def regular_grid(self, fi):
        """oracle.regular_patch_points of face fi, run on its 1-ring of faces (the same answer as
        on the whole mesh: every face the lattice walk and the corner checks touch is there).
        None where the face is not regular."""
        local = self.local_faces(fi)
        try:
            return oracle.regular_patch_points(self.X, [self.F[g] for g in local], 0)
        except oracle.OracleError:
            return None


def child_domains(D):
    """Domain corners of the 4 children of quads with corners D (..., 4, 2) (the oracle's child
    rule: child j = (D_j, (D_j + D_j+1)/2, centre, (D_j-1 + D_j)/2))."""
    D = np.asarray(D)
    c = D.mean(axis=-2)
    out = []
    for j in range(4):
        out.append(np.stack([D[..., j, :], (D[..., j, :] + D[..., (j + 1) % 4, :]) / 2, c,
                             (D[..., (j - 1) % 4, :] + D[..., j, :]) / 2], axis=-2))
    return np.stack(out, axis=-3).reshape(-1, 4, 2) if D.ndim == 3 else np.stack(out)


@functools.lru_cache(maxsize=None)
def whole_refinement(name, levels):
    c = case(name)
    X, F = oracle.catmull_clark_levels(c.vertices, c.faces, levels)
    ptex, D = oracle.face_domain_corners(c.faces, levels)
    return FineMesh(X, F, ptex, D, levels)


def ev_targets(c):
    """Cage vertices that are extraordinary (interior valence != 4, boundary valence != 3)."""
    val = oracle.vertex_valences(len(c.vertices), c.faces)
    bnb = oracle.boundary_neighbours(len(c.vertices), c.faces)
    used = {i for f in c.faces for i in f}
    return [v for v in sorted(used) if val[v] != (3 if v in bnb else 4)]


def _rings(F, vertex_faces, seeds, rings):
    """Faces within ``rings`` face-rings of the seed vertices (ring 1: faces holding a seed)."""
    verts = set(seeds)
    faces = set()
    for _ in range(rings):
        new = set()
        for v in verts:
            new.update(vertex_faces[v])
        new -= faces
        faces |= new
        verts = {i for fi in new for i in F[fi]} | verts
    return faces


def face_ring_distance(F, vertex_faces, seed, rings):
    """{face: ring number (1..rings)} around one seed vertex."""
    dist = {}
    verts = {seed}
    for r in range(1, rings + 1):
        new = set()
        for v in verts:
            new.update(g for g in vertex_faces[v] if g not in dist)
        for g in new:
            dist[g] = r
        verts = {i for g in new for i in F[g]}
    return dist


def _crop(X, F, ptex, D, targets, rings):
    """Keep the faces within ``rings`` of the targets (closing bow-ties), compact the vertices."""
    vf = defaultdict(list)
    for fi, f in enumerate(F):
        for i in f:
            vf[i].append(fi)
    keep = _rings(F, vf, targets, rings)
    while True:                                  # a vertex whose kept faces form two fans: add all
        sub = [F[g] for g in sorted(keep)]
        bnb = defaultdict(list)
        for (a, b), fs in oracle.edge_face_map(sub).items():
            if len(fs) == 1:
                bnb[a].append(b)
                bnb[b].append(a)
        bad = [v for v, nb in bnb.items() if len(nb) > 2]
        if not bad:
            break
        for v in bad:
            keep.update(vf[v])
    order = sorted(keep)
    used = sorted({i for g in order for i in F[g]})
    new_id = {old: k for k, old in enumerate(used)}
    Fc = [[new_id[i] for i in F[g]] for g in order]
    return (X[used], Fc, ptex[order], D[order], [new_id[t] for t in targets])


def cropped_refinements(name, levels, rings=4):
    """Meshes refined 1..max(levels) times around every EV of the cage (and the centre of every
    non-quad face), cropped at every level to ``rings`` face-rings around them. Returns
    {level: FineMesh} for the requested levels. Only faces well inside the crop (a few rings)
    are exact; see test_cropped_refinement_is_exact."""
    return _cropped(name, tuple(sorted(levels)), rings)


@functools.lru_cache(maxsize=None)
def _cropped(name, levels, rings):
    c = case(name)
    X0, F0 = np.asarray(c.vertices, dtype=np.float64), oracle.as_faces(c.faces)
    X, F = oracle.catmull_clark(X0, F0)
    nf, ne = len(F0), len(oracle.edge_list(F0)[0])
    ptex, D = oracle.face_domain_corners(F0, 1)
    targets = [nf + ne + v for v in ev_targets(c)] + [fi for fi, f in enumerate(F0) if len(f) != 4]
    out = {}
    lev = 1
    while True:
        if lev in levels:
            Xc, Fc, pc, Dc, tc = _crop(X, F, ptex, D, targets, rings)
            out[lev] = FineMesh(Xc, Fc, pc, Dc, lev, tc)
        if lev >= levels[-1]:
            return out
        X, F, ptex, D, targets = _crop(X, F, ptex, D, targets, rings)
        nf, ne = len(F), len(oracle.edge_list(F)[0])
        X, F = oracle.catmull_clark(X, F)
        ptex = np.repeat(ptex, 4)
        D = child_domains(D)
        targets = [nf + ne + t for t in targets]
        lev += 1


@dataclasses.dataclass
class Reference:
    ptex: np.ndarray     # (Q,)
    u: np.ndarray        # (Q,)
    v: np.ndarray        # (Q,)
    values: dict         # field -> (Q, 3)
    where: list          # (level, fine face, s, t) per query, for messages

    def __len__(self):
        return len(self.ptex)

    @staticmethod
    def concat(refs):
        refs = [r for r in refs if len(r)]
        if not refs:
            return Reference(np.zeros(0, int), np.zeros(0), np.zeros(0),
                             {k: np.zeros((0, 3)) for k in FIELDS}, [])
        return Reference(np.concatenate([r.ptex for r in refs]), np.concatenate([r.u for r in refs]),
                         np.concatenate([r.v for r in refs]),
                         {k: np.concatenate([r.values[k] for r in refs]) for k in FIELDS},
                         [w for r in refs for w in r.where])


def reference_values(mesh: FineMesh, faces, st):
    """Exact values at (s, t) in the given regular fine faces, mapped to the coarse ptex frame.

    The fine face sits in its coarse ptex face as the affine image of [0, 1]^2 with corners D;
    J = [D1 - D0, D3 - D0] (columns d(u, v)/ds, d(u, v)/dt), so dP/d(u, v) = dP/d(s, t) inv(J)
    and H_uv = inv(J)^T H_st inv(J)."""
    st = np.asarray(st, dtype=np.float64)
    s, t = st[:, 0], st[:, 1]
    ptex, U, vals, where = [], [], {k: [] for k in FIELDS}, []
    for fi in faces:
        P = mesh.regular_grid(fi)
        if P is None:
            raise oracle.OracleError(f"fine face {fi} is not regular")
        D = mesh.D[fi]
        J = np.stack([D[1] - D[0], D[3] - D[0]], axis=1)
        Ji = np.linalg.inv(J)
        pos = oracle.bspline_patch(P, s, t)
        ds, dt = oracle.bspline_patch(P, s, t, du=1), oracle.bspline_patch(P, s, t, dv=1)
        dss = oracle.bspline_patch(P, s, t, du=2)
        dst = oracle.bspline_patch(P, s, t, du=1, dv=1)
        dtt = oracle.bspline_patch(P, s, t, dv=2)
        G = np.stack([ds, dt], axis=-1)                                # (S, 3, 2)
        Guv = G @ Ji
        H = np.stack([np.stack([dss, dst], -1), np.stack([dst, dtt], -1)], -2)   # (S, 3, 2, 2)
        Huv = np.einsum("ai,skab,bj->skij", Ji, H, Ji)
        vals["position"].append(pos)
        vals["du"].append(Guv[..., 0])
        vals["dv"].append(Guv[..., 1])
        vals["duu"].append(Huv[..., 0, 0])
        vals["duv"].append(Huv[..., 0, 1])
        vals["dvv"].append(Huv[..., 1, 1])
        ptex.append(np.full(len(s), mesh.ptex[fi]))
        U.append(oracle.bilinear(D, s, t))
        where += [(mesh.level, fi, float(a), float(b)) for a, b in zip(s, t)]
    if not faces:
        return Reference.concat([])
    U = np.concatenate(U)
    return Reference(np.concatenate(ptex), U[:, 0], U[:, 1],
                     {k: np.concatenate(vals[k]) for k in FIELDS}, where)


def regular_faces(mesh: FineMesh, candidates=None):
    cand = range(len(mesh.F)) if candidates is None else candidates
    return [fi for fi in cand if mesh.regular_grid(fi) is not None]


S3 = (1e-3, 0.3, 0.999)
ST_GRID = np.array([(a, b) for a in S3 for b in S3])
ST_DEEP = np.array([(1e-3, 1e-3), (0.5, 0.5), (0.999, 0.999), (1e-3, 0.999), (0.999, 1e-3)])


@functools.lru_cache(maxsize=None)
def global_reference(name, levels=(1, 2, 3), per_level=40, seed=0):
    """Samples on randomly chosen regular faces of the whole mesh refined k times."""
    rng = np.random.default_rng(seed)
    refs = []
    for k in levels:
        mesh = whole_refinement(name, k)
        order = rng.permutation(len(mesh.F))
        chosen = []
        for fi in order:
            if len(chosen) >= per_level:
                break
            if mesh.regular_grid(int(fi)) is not None:
                chosen.append(int(fi))
        refs.append(reference_values(mesh, chosen, ST_GRID))
    return Reference.concat(refs)


@functools.lru_cache(maxsize=None)
def deep_reference(name, levels=(4, 6, 9), per_ptex=2, rings=(2, 3)):
    """Samples on regular faces 2-3 face-rings from every EV (and n-gon centre) at deep levels:
    they sit within a few 2^-k of the EV in the coarse ptex domain. Up to ``per_ptex`` faces
    for every coarse ptex face around every target, so every face around an EV (boundary f0,
    inner faces, the mirrored last face, n-gon sub-faces) is sampled."""
    c = case(name)
    if not ev_targets(c) and all(len(f) == 4 for f in c.faces):
        return Reference.concat([])
    meshes = cropped_refinements(name, levels)
    refs = []
    for k in levels:
        mesh = meshes[k]
        chosen = []
        for t in mesh.targets:
            dist = face_ring_distance(mesh.F, mesh.vertex_faces, t, max(rings))
            cand = sorted((d, g) for g, d in dist.items() if d in rings)
            count = defaultdict(int)
            for _, g in cand:
                p = int(mesh.ptex[g])
                if count[p] >= per_ptex or g in chosen:
                    continue
                if mesh.regular_grid(g) is not None:
                    chosen.append(g)
                    count[p] += 1
        refs.append(reference_values(mesh, chosen, ST_DEEP))
    return Reference.concat(refs)


DERIV_ORDER = {"position": 0, "du": 1, "dv": 1, "duu": 2, "duv": 2, "dvv": 2}


def compare(got: dict, ref: Reference, diag, pos_tol=1e-12, der_tol=1e-10, floor=1e-2, fields=FIELDS,
            roundoff=4.0):
    """Assert positions within pos_tol * diag and derivatives within der_tol of
    max(|ref_i|, floor * max_j |ref_j|) per point. Returns {field: worst relative error}.

    The oracle's own round-off grows with the refinement level k: its control points carry
    ~eps * diag of rounding and a d-th derivative in the coarse frame multiplies them by
    (2^k)^d. That much (times ``roundoff``) is added to the derivative tolerance (it only
    matters for second derivatives at k >= 8, where it is ~1e-10 absolute)."""
    worst = {}
    problems = []
    levels = np.array([w[0] for w in ref.where], dtype=np.float64)
    eps = np.finfo(np.float64).eps
    for name in fields:
        g, r = got[name], ref.values[name]
        err = np.linalg.norm(g - r, axis=1)
        if name == "position":
            scale = np.full(len(r), diag)
            tol = pos_tol
        else:
            mag = np.linalg.norm(r, axis=1)
            scale = np.maximum(mag, floor * mag.max() if mag.size else 0.0)
            scale = np.where(scale > 0, scale, 1.0)
            tol = der_tol
        raw = err / scale
        worst[name] = float(np.nanmax(raw)) if raw.size else 0.0
        if name != "position":
            noise = roundoff * eps * diag * (2.0 ** levels) ** DERIV_ORDER[name]
            err = np.maximum(err - noise, 0.0)
        rel = err / scale
        rel = np.where(np.isfinite(rel), rel, np.inf)
        bad = np.flatnonzero(~(rel <= tol))
        if bad.size:
            i = bad[np.argmax(np.where(np.isfinite(rel[bad]), rel[bad], 1e300))]
            problems.append(f"{name}: {bad.size}/{len(r)} queries off, worst query {i} "
                            f"(ptex {ref.ptex[i]}, u {ref.u[i]!r}, v {ref.v[i]!r}; fine level/face/s/t "
                            f"{ref.where[i]}): got {g[i]}, expected {r[i]}, rel err {rel[i]:.3g} "
                            f"> {tol:g}")
    assert not problems, "\n".join(problems)
    return worst


# --------------------------------------------------------------------------- edges

def quad_edge_uv(j, tau):
    """(u, v) on edge j of a quad's ptex domain at fraction tau from corner j to corner j + 1."""
    tau = float(tau)
    return [(tau, 0.0), (1.0, tau), (1.0 - tau, 1.0), (0.0, 1.0 - tau)][j]


def edge_point(face_sizes, offsets, face, j, tau):
    """(ptex, u, v, dP/dtau as a combination (a_du, a_dv)) of the point at fraction tau along edge
    j (corner j -> j + 1) of a cage face. n-gons: the first half is sub-face j's u-edge (v = 0),
    the second half sub-face (j + 1)'s v-edge (u = 0), both running from their corner to the
    edge midpoint."""
    n = int(face_sizes[face])
    base = int(offsets[face])
    if n == 4:
        u, v = quad_edge_uv(j, tau)
        return base, u, v, [(1, 0), (0, 1), (-1, 0), (0, -1)][j]
    if tau <= 0.5:
        return base + j, 2.0 * tau, 0.0, (2, 0)
    return base + (j + 1) % n, 0.0, 2.0 * (1.0 - tau), (0, -2)


TAUS = (0.0, 0.2, 0.5, 0.7, 1.0)


@functools.lru_cache(maxsize=None)
def edge_queries(name):
    """Pairs of queries meeting at the same surface point across every interior edge (and every
    internal edge of an n-gon's sub-faces), plus boundary-edge queries.

    Returns dict with arrays: pa, pb (ptex, u, v triples of the two sides), normal_ok (assert the
    tangent plane there), label; boundary: ptex, u, v, expected position, expected d/dtau,
    tangent combination (a_du, a_dv), tangent_ok."""
    from ccjax import VertexKind

    t = topology(name)
    c = case(name)
    sizes, off = t.face_sizes, t.ptex_offsets
    val, bnd = t.vertex_valence, t.vertex_boundary
    fv, nxt = t.face_vertices, t.corner_next
    A, B, ok, label = [], [], [], []

    def no_unique_normal(vertex):          # DESIGN section 2: boundary EVs of valence >= 6
        return bool(bnd[vertex]) and val[vertex] >= 6

    for cnr in range(t.num_corners):
        tw = t.corner_twin[cnr]
        if tw < 0 or tw < cnr:
            continue
        f, j = int(t.corner_face[cnr]), int(t.corner_index[cnr])
        g, jj = int(t.face_neighbor[cnr]), int(t.face_neighbor_edge[cnr])
        assert t.corner_face[tw] == g and t.corner_index[tw] == jj
        a, b = int(fv[cnr]), int(fv[nxt[cnr]])
        for tau in TAUS:
            A.append(edge_point(sizes, off, f, j, tau)[:3])
            B.append(edge_point(sizes, off, g, jj, 1.0 - tau)[:3])
            end = a if tau == 0.0 else b if tau == 1.0 else None
            ok.append(end is None or not no_unique_normal(end))
            label.append(f"edge {a}->{b} (face {f} edge {j} / face {g} edge {jj}) tau {tau}")
    for f in range(t.num_faces):
        n = int(sizes[f])
        if n == 4:
            continue
        for j in range(n):
            for s in (0.0, 0.3, 0.8, 1.0):
                A.append((off[f] + j, 1.0, s))
                B.append((off[f] + (j + 1) % n, s, 1.0))
                ok.append(True)
                label.append(f"face {f}: P_{j}(1, {s}) vs P_{(j + 1) % n}({s}, 1)")
    # boundary edges: the limit boundary is the cubic B-spline of the boundary vertices
    bnb = oracle.boundary_neighbours(len(c.vertices), c.faces)
    bq, bpos, btan, bcomb, bok = [], [], [], [], []
    X = np.asarray(c.vertices, dtype=np.float64)
    for cnr in range(t.num_corners):
        if t.corner_twin[cnr] >= 0:
            continue
        f, j = int(t.corner_face[cnr]), int(t.corner_index[cnr])
        a, b = int(fv[cnr]), int(fv[nxt[cnr]])
        pa = [w for w in bnb[a] if w != b]
        pb = [w for w in bnb[b] if w != a]
        pa, pb = (pa[0] if pa else b), (pb[0] if pb else a)
        pts = X[[pa, a, b, pb]]
        for tau in TAUS:
            p, u, v, comb = edge_point(sizes, off, f, j, tau)
            bq.append((p, u, v))
            bpos.append(oracle.bspline_basis(tau) @ pts)
            btan.append(oracle.bspline_basis(tau, 1) @ pts)
            bcomb.append(comb)
            end = a if tau == 0.0 else b if tau == 1.0 else None
            bok.append(end is None or t.vertex_kind[end] != VertexKind.BOUNDARY_EV)
    return dict(pa=np.array(A).reshape(-1, 3), pb=np.array(B).reshape(-1, 3), normal_ok=np.array(ok, bool),
                label=label, bq=np.array(bq).reshape(-1, 3), bpos=np.array(bpos).reshape(-1, 3),
                btan=np.array(btan).reshape(-1, 3), bcomb=np.array(bcomb).reshape(-1, 2),
                btan_ok=np.array(bok, bool))


# --------------------------------------------------------------------------- one call per cage

def deep_reference_for(name):
    if name == "spot":
        return deep_reference(name, levels=(4, 7), per_ptex=1)
    return deep_reference(name)


@functools.lru_cache(maxsize=None)
def case_evaluation(name):
    """Every fixed query set of test_evaluate and test_evaluate_props for one cage, evaluated in
    ONE order-2 call (one compilation per cage and session). Returns {part: (got dict, queries)}:
    global / deep (Reference), limit (vertex_corner_queries tuple), edge_a / edge_b / boundary
    (edge_queries dict)."""
    parts = []
    glob = global_reference(name)
    parts.append(("global", glob, glob.ptex, glob.u, glob.v))
    deep = deep_reference_for(name)
    parts.append(("deep", deep, deep.ptex, deep.u, deep.v))
    lp = vertex_corner_queries(name)
    parts.append(("limit", lp, lp[0], lp[1], lp[2]))
    eq = edge_queries(name)
    for key, arr in (("edge_a", eq["pa"]), ("edge_b", eq["pb"]), ("boundary", eq["bq"])):
        parts.append((key, eq, arr[:, 0].astype(int), arr[:, 1], arr[:, 2]))
    face = np.concatenate([p[2] for p in parts]).astype(np.int64)
    u = np.concatenate([p[3] for p in parts])
    v = np.concatenate([p[4] for p in parts])
    got = evaluate_np(surface(name), face, u, v, order=2)
    out, lo = {}, 0
    for key, q, f, _, _ in parts:
        hi = lo + len(f)
        out[key] = ({k: val[lo:hi] for k, val in got.items()}, q)
        lo = hi
    return out
