"""An independent, slow, obviously-correct reference for the tests.

Nothing here imports ccjax: every function takes plain arrays, vertices (V, d)
(d = 3 for positions; any d works, e.g. an identity matrix to read off the
subdivision matrix) and faces as a list of lists of vertex ids, and is written
with dicts and Python loops straight from the rules of DESIGN.md sections 2
and 5.

Conventions (those of notes/API_SPEC.md):

* Edges are numbered by first appearance when walking the faces in order and
  each face's corners in order; edge j of a face runs from corner j to corner
  j + 1, and an edge is oriented as first met.
* One Catmull-Clark step orders the new vertices as face points (face order),
  edge points (edge order), vertex points (vertex order). A vertex that is in
  no face keeps its position (its vertex point is itself; its limit point too).
* Face f with corners c_0 .. c_(n-1) gives n child quads, in order j = 0..n-1,
  child j = (vertex point of c_j, edge point of c_j c_(j+1), face point of f,
  edge point of c_(j-1) c_j).
* Patches: ``bspline_patch(P, u, v)`` takes a (4, 4, d) grid with
  P[row][col], the row index along v and the column index along u, and
  evaluates the middle cell: (u, v) = (0, 0) at P[1][1], (1, 0) at P[1][2],
  (0, 1) at P[2][1]. ``regular_patch_points`` returns such a grid with the
  ptex orientation of a quad face: (0, 0) at its first vertex, u towards its
  second, v towards its last.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

__all__ = [
    "OracleError", "as_faces", "edge_list", "edge_face_map", "vertex_valences",
    "boundary_neighbours", "catmull_clark", "catmull_clark_levels", "subdivision_matrix",
    "limit_points", "bspline_basis", "bspline_patch", "regular_patch_points",
    "child_ptex_to_parent", "ptex_count", "face_domain_corners", "bilinear",
]


class OracleError(ValueError):
    """The oracle was given something it does not handle (non-manifold edge, irregular face...)."""


def as_faces(faces):
    return [[int(i) for i in f] for f in faces]


# --------------------------------------------------------------------------- topology helpers

def edge_list(faces):
    """Edges by first appearance: (edges, index) with edges a list of (a, b) as first met and
    index a dict {(min, max): edge id}."""
    edges, index = [], {}
    for f in as_faces(faces):
        n = len(f)
        for j in range(n):
            a, b = f[j], f[(j + 1) % n]
            key = (min(a, b), max(a, b))
            if key not in index:
                index[key] = len(edges)
                edges.append((a, b))
    return edges, index


def edge_face_map(faces):
    """{(min, max): [face ids in the order met]} (a face appears once per corner using the edge)."""
    result = defaultdict(list)
    for fi, f in enumerate(as_faces(faces)):
        n = len(f)
        for j in range(n):
            a, b = f[j], f[(j + 1) % n]
            result[(min(a, b), max(a, b))].append(fi)
    return dict(result)


def vertex_valences(num_vertices, faces):
    """Number of distinct edges at every vertex (boundary vertices too)."""
    val = [0] * num_vertices
    for a, b in edge_list(faces)[0]:
        val[a] += 1
        val[b] += 1
    return val


def boundary_neighbours(num_vertices, faces):
    """{vertex: [other ends of its boundary edges]} for every boundary vertex."""
    nb = defaultdict(list)
    for (a, b), fs in edge_face_map(faces).items():
        if len(fs) == 1:
            nb[a].append(b)
            nb[b].append(a)
        elif len(fs) != 2:
            raise OracleError(f"edge {(a, b)} has {len(fs)} faces")
    return dict(nb)


def ptex_count(faces):
    return sum(1 if len(f) == 4 else len(f) for f in faces)


# --------------------------------------------------------------------------- one subdivision step

def catmull_clark(vertices, faces):
    """One Catmull-Clark step with the edge-only boundary rule.

    Returns (new_vertices (F + E + V, d) float array, new_faces list of 4-lists)."""
    X = np.asarray(vertices, dtype=np.float64)
    if X.ndim == 1:
        X = X[:, None]
    faces = as_faces(faces)
    nv = X.shape[0]
    edges, eindex = edge_list(faces)
    efaces = edge_face_map(faces)
    nf, ne = len(faces), len(edges)

    # face points
    face_pts = []
    for f in faces:
        acc = np.zeros(X.shape[1])
        for i in f:
            acc = acc + X[i]
        face_pts.append(acc / len(f))

    # edge points
    edge_pts = []
    for (a, b) in edges:
        fs = efaces[(min(a, b), max(a, b))]
        if len(fs) == 2:
            edge_pts.append((X[a] + X[b] + face_pts[fs[0]] + face_pts[fs[1]]) / 4.0)
        elif len(fs) == 1:
            edge_pts.append((X[a] + X[b]) / 2.0)
        else:
            raise OracleError(f"edge {(a, b)} has {len(fs)} faces")

    # vertex points
    v_faces = defaultdict(list)
    for fi, f in enumerate(faces):
        for i in f:
            v_faces[i].append(fi)
    v_nbrs = defaultdict(list)
    for (a, b) in edges:
        v_nbrs[a].append(b)
        v_nbrs[b].append(a)
    bnb = boundary_neighbours(nv, faces)
    vert_pts = []
    for v in range(nv):
        if v not in v_faces:                       # unused vertex: keeps its position
            vert_pts.append(X[v].copy())
        elif v in bnb:
            if len(bnb[v]) != 2:                   # a bow-tie has 4: refuse
                raise OracleError(f"vertex {v} has {len(bnb[v])} boundary edges")
            prev, nxt = bnb[v]
            vert_pts.append((X[prev] + 6.0 * X[v] + X[nxt]) / 8.0)
        else:
            n = len(v_nbrs[v])
            Q = sum(face_pts[fi] for fi in v_faces[v]) / len(v_faces[v])
            R = sum((X[v] + X[w]) / 2.0 for w in v_nbrs[v]) / n
            vert_pts.append((Q + 2.0 * R + (n - 3) * X[v]) / n)

    new_vertices = np.array(face_pts + edge_pts + vert_pts, dtype=np.float64).reshape(nf + ne + nv, -1)

    FP = lambda fi: fi                                              # noqa: E731
    EP = lambda a, b: nf + eindex[(min(a, b), max(a, b))]           # noqa: E731
    VP = lambda v: nf + ne + v                                      # noqa: E731
    new_faces = []
    for fi, f in enumerate(faces):
        n = len(f)
        for j in range(n):
            c, cn, cp = f[j], f[(j + 1) % n], f[(j - 1) % n]
            new_faces.append([VP(c), EP(c, cn), FP(fi), EP(cp, c)])
    return new_vertices, new_faces


def catmull_clark_levels(vertices, faces, levels):
    X, F = np.asarray(vertices, dtype=np.float64), as_faces(faces)
    for _ in range(levels):
        X, F = catmull_clark(X, F)
    return X, F


def subdivision_matrix(num_vertices, faces, levels=1):
    """Dense (V_fine, V_coarse) matrix of ``levels`` steps (apply the rules to the identity)."""
    M, _ = catmull_clark_levels(np.eye(num_vertices), faces, levels)
    return M


# --------------------------------------------------------------------------- limit points

def limit_points(vertices, faces):
    """Limit positions of the cage vertices (DESIGN.md section 5 masks).

    Interior, valence N, e_i edge neighbours, c_j centroids of the N faces around:
    ((N^2 - N) v + 2 sum e_i + 4 sum c_j) / (N (N + 5)); boundary: (prev + 4 v + next) / 6.
    Unused vertices keep their position."""
    X = np.asarray(vertices, dtype=np.float64)
    faces = as_faces(faces)
    v_faces = defaultdict(list)
    for fi, f in enumerate(faces):
        for i in f:
            v_faces[i].append(fi)
    v_nbrs = defaultdict(list)
    for (a, b) in edge_list(faces)[0]:
        v_nbrs[a].append(b)
        v_nbrs[b].append(a)
    bnb = boundary_neighbours(len(X), faces)
    out = X.copy()
    for v in range(len(X)):
        if v not in v_faces:
            continue
        if v in bnb:
            if len(bnb[v]) != 2:
                raise OracleError(f"vertex {v} has {len(bnb[v])} boundary edges")
            prev, nxt = bnb[v]
            out[v] = (X[prev] + 4.0 * X[v] + X[nxt]) / 6.0
        else:
            N = len(v_nbrs[v])
            if len(v_faces[v]) != N:
                raise OracleError(f"vertex {v}: {N} edges but {len(v_faces[v])} faces")
            sum_e = sum(X[w] for w in v_nbrs[v])
            sum_c = sum(np.mean(X[faces[fi]], axis=0) for fi in v_faces[v])
            out[v] = ((N * N - N) * X[v] + 2.0 * sum_e + 4.0 * sum_c) / (N * (N + 5))
    return out


# --------------------------------------------------------------------------- B-spline patches

def bspline_basis(t, d=0):
    """The four uniform cubic B-spline basis functions (or their d-th derivative) at t.

    B0 = (1-t)^3/6, B1 = (3t^3 - 6t^2 + 4)/6, B2 = (-3t^3 + 3t^2 + 3t + 1)/6, B3 = t^3/6.
    Returns an array of shape t.shape + (4,)."""
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    if d == 0:
        b = [s ** 3 / 6, (3 * t ** 3 - 6 * t ** 2 + 4) / 6, (-3 * t ** 3 + 3 * t ** 2 + 3 * t + 1) / 6, t ** 3 / 6]
    elif d == 1:
        b = [-s ** 2 / 2, (9 * t ** 2 - 12 * t) / 6, (-9 * t ** 2 + 6 * t + 3) / 6, t ** 2 / 2]
    elif d == 2:
        b = [s, 3 * t - 2, -3 * t + 1, t]
    elif d == 3:
        one = np.ones_like(t)
        b = [-one, 3 * one, -3 * one, one]
    else:
        b = [np.zeros_like(t)] * 4
    return np.stack(b, axis=-1)


def bspline_patch(P, u, v, du=0, dv=0):
    """Uniform bicubic B-spline patch (middle cell of the 4 x 4 grid P[row = v][col = u]).

    S(u, v) = sum_i sum_j B_i(v) B_j(u) P[i][j]; du / dv select partial derivatives.
    u and v may be arrays (broadcast); the result has shape broadcast(u, v).shape + (d,)."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape[:2] != (4, 4):
        raise OracleError(f"bspline_patch needs a (4, 4, d) grid, got {P.shape}")
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    Bu = bspline_basis(u, du)          # (..., 4) over columns j
    Bv = bspline_basis(v, dv)          # (..., 4) over rows i
    return np.einsum("...i,...j,ijk->...k", Bv, Bu, P)


def _corner_regular(v, v_faces, v_nbrs, bnb, faces):
    """A corner is regular if interior of valence 4 with 4 quads around, or boundary of valence 3
    with 2 quads around."""
    nfaces = len(v_faces[v])
    if any(len(faces[fi]) != 4 for fi in v_faces[v]):
        return False
    if v in bnb:
        return len(v_nbrs[v]) == 3 and nfaces == 2
    return len(v_nbrs[v]) == 4 and nfaces == 4


def regular_patch_points(vertices, faces, face_id):
    """The 4 x 4 B-spline control grid of a regular quad face, as P[row = v][col = u].

    (0, 0) is at the face's first vertex (P[1][1]), u towards its second (P[1][2]), v towards
    its last (P[2][1]). Supported: interior faces whose 4 corners are regular interior vertices,
    and faces with one boundary edge or two opposite boundary edges whose boundary corners are
    regular boundary vertices (valence 3); a missing row/column is extrapolated,
    p_phantom = 2 p_boundary - p_inner. A face with a corner of valence 2 (or any other
    irregular corner) is not regular: OracleError.

    The grid is found by laying the faces around the face on an integer lattice: across the
    edge a -> b of a placed face (interior on its left) lies the face holding b -> a, whose two
    other vertices sit one step to the right of a and b."""
    X = np.asarray(vertices, dtype=np.float64)
    faces = as_faces(faces)
    face = faces[face_id]
    if len(face) != 4:
        raise OracleError(f"face {face_id} is not a quad")
    v_faces = defaultdict(list)
    for fi, f in enumerate(faces):
        for i in f:
            v_faces[i].append(fi)
    v_nbrs = defaultdict(list)
    for (a, b) in edge_list(faces)[0]:
        v_nbrs[a].append(b)
        v_nbrs[b].append(a)
    bnb = boundary_neighbours(len(X), faces)
    for c in face:
        if not _corner_regular(c, v_faces, v_nbrs, bnb, faces):
            raise OracleError(f"face {face_id}: corner {c} is not regular")

    directed = {}                          # (a, b) -> (face id, position of a in that face)
    for fi, f in enumerate(faces):
        for j in range(len(f)):
            directed[(f[j], f[(j + 1) % len(f)])] = (fi, j)

    # lattice positions as (col = u, row = v)
    pos = {face[0]: (1, 1), face[1]: (2, 1), face[2]: (2, 2), face[3]: (1, 2)}
    at = {p: vid for vid, p in pos.items()}
    placed = {face_id}
    queue = [face_id]
    inside = lambda p: 0 <= p[0] <= 3 and 0 <= p[1] <= 3          # noqa: E731

    def assign(vid, p):
        if vid in pos and pos[vid] != p:
            raise OracleError(f"face {face_id}: vertex {vid} met at two lattice points")
        if p in at and at[p] != vid:
            raise OracleError(f"face {face_id}: lattice point {p} holds two vertices")
        pos[vid] = p
        at[p] = vid

    while queue:
        fi = queue.pop(0)
        f = faces[fi]
        for j in range(4):
            a, b = f[j], f[(j + 1) % 4]
            if (b, a) not in directed:
                continue                    # boundary edge
            g, k = directed[(b, a)]         # g has b at k, a at k + 1
            if g in placed:
                continue
            G = faces[g]
            if len(G) != 4:
                continue
            pa, pb = pos[a], pos[b]
            d = (pb[0] - pa[0], pb[1] - pa[1])
            out = (d[1], -d[0])             # right of a -> b
            x = G[(k + 2) % 4]              # after a
            y = G[(k + 3) % 4]              # after x, before b
            px = (pa[0] + out[0], pa[1] + out[1])
            py = (pb[0] + out[0], pb[1] + out[1])
            if not (inside(px) and inside(py)):
                continue
            assign(x, px)
            assign(y, py)
            placed.add(g)
            queue.append(g)

    grid = [[None] * 4 for _ in range(4)]
    for (col, row), vid in at.items():
        grid[row][col] = X[vid]

    def row_missing(r):
        return all(grid[r][c] is None for c in range(4))

    def col_missing(c):
        return all(grid[r][c] is None for r in range(4))

    # phantom rows / columns (never two adjacent sides: that would be a valence-2 corner)
    for r_out, r_b, r_in in ((0, 1, 2), (3, 2, 1)):
        if row_missing(r_out):
            for c in range(4):
                if grid[r_b][c] is None or grid[r_in][c] is None:
                    raise OracleError(f"face {face_id}: cannot extrapolate row {r_out}")
                grid[r_out][c] = 2.0 * grid[r_b][c] - grid[r_in][c]
    for c_out, c_b, c_in in ((0, 1, 2), (3, 2, 1)):
        if col_missing(c_out):
            for r in range(4):
                if grid[r][c_b] is None or grid[r][c_in] is None:
                    raise OracleError(f"face {face_id}: cannot extrapolate column {c_out}")
                grid[r][c_out] = 2.0 * grid[r][c_b] - grid[r][c_in]
    for r in range(4):
        for c in range(4):
            if grid[r][c] is None:
                raise OracleError(f"face {face_id}: control point ({r}, {c}) missing")
    return np.array(grid, dtype=np.float64)


def child_ptex_to_parent(j, s, t):
    """Child j of a quad (from ``catmull_clark``) in its own ptex (s, t) -> the parent quad's (u, v).

    child 0: (s/2, t/2); child 1: (1 - t/2, s/2); child 2: (1 - s/2, 1 - t/2); child 3: (t/2, 1 - s/2).
    (For an n-gon, child j *is* ptex sub-face j with the same (u, v).)"""
    s, t = np.asarray(s, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if j == 0:
        return s / 2, t / 2
    if j == 1:
        return 1 - t / 2, s / 2
    if j == 2:
        return 1 - s / 2, 1 - t / 2
    if j == 3:
        return t / 2, 1 - s / 2
    raise OracleError(f"a quad has children 0..3, not {j}")


def face_domain_corners(faces, levels, ptex_offsets=None):
    """For every face of the mesh refined ``levels`` times: (coarse ptex id, (4, 2) corner
    coordinates of that fine face in the coarse ptex face's (u, v) domain).

    Tracked straight through the child rule: child j of a quad with domain corners D_0..D_3 has
    corners (D_j, (D_j + D_(j+1))/2, centre, (D_(j-1) + D_j)/2); child j of an n-gon is ptex
    sub-face j, corners (0,0), (1,0), (1,1), (0,1)."""
    faces = as_faces(faces)
    if levels < 1:
        raise OracleError("levels >= 1")
    ptex, dom = [], []
    pid = 0
    for f in faces:
        n = len(f)
        if n == 4:
            D = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
            for j in range(4):
                ptex.append(pid)
                dom.append(np.array([D[j], (D[j] + D[(j + 1) % 4]) / 2, D.mean(axis=0),
                                     (D[j - 1] + D[j]) / 2]))
            pid += 1
        else:
            for j in range(n):
                ptex.append(pid)
                dom.append(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
                pid += 1
    for _ in range(levels - 1):
        nptex, ndom = [], []
        for p, D in zip(ptex, dom):
            for j in range(4):
                nptex.append(p)
                ndom.append(np.array([D[j], (D[j] + D[(j + 1) % 4]) / 2, D.mean(axis=0),
                                      (D[j - 1] + D[j]) / 2]))
        ptex, dom = nptex, ndom
    return np.array(ptex), np.array(dom)


def bilinear(D, s, t):
    """Bilinear interpolation of 4 corners D (4, k) ((0,0), (1,0), (1,1), (0,1)) at (s, t)."""
    s, t = np.asarray(s, dtype=np.float64)[..., None], np.asarray(t, dtype=np.float64)[..., None]
    D = np.asarray(D, dtype=np.float64)
    return ((1 - s) * (1 - t) * D[..., 0, :] + s * (1 - t) * D[..., 1, :]
            + s * t * D[..., 2, :] + (1 - s) * t * D[..., 3, :])

