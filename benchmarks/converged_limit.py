"""A converged Catmull-Clark limit reference that no approximate patch touches.

For a query (ptex face, u, v) of a cage: cut out the face and every face that shares a
vertex with it, refine only that little mesh (edge-only boundary rule, no creases),
step into the child face that holds the point, cut out that child with its one-ring
again, and repeat until the face holding the point is a regular bicubic B-spline patch
(a quad whose four corners are regular: interior valence 4 with four quads around, or
boundary valence 3 with two quads); evaluate that patch exactly.

Why the cut-out is exact: the limit surface over a face depends only on the face and
its one-ring, and one Catmull-Clark step of that one-ring gives the correct positions of
every vertex of each child's one-ring (vertex points of the face's corners, edge points
of the edges at its corners, face points of the faces at its corners). The artificial
boundary of the cut-out only spoils points outside the region that is kept.

Precision: the mesh is recentred on the current face at every step (translation
commutes with subdivision, the offset is added back at the end) and the arithmetic is
numpy.longdouble (80-bit on x86), so that derivatives near an extraordinary vertex,
2^k times differences of points 2^-k apart, keep their digits.

This uses nothing of ccjax's evaluator; only tests/oracle.py's B-spline patch helpers
(regular_patch_points, bspline_patch) at the very end, in float64 on recentred points.
"""

from __future__ import annotations

import os
import sys
from collections import defaultdict

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import oracle  # noqa: E402

LD = np.longdouble
MAX_STEPS = 80


def _cc_step(X, faces):
    """One Catmull-Clark step (edge-only boundary) of a small mesh, tolerant of the odd
    vertices of an artificial boundary (whose values are never used).

    Children in the order of tests/oracle.catmull_clark: child j of face f is
    (VP c_j, EP c_j c_j+1, FP f, EP c_j-1 c_j)."""
    nv = X.shape[0]
    edges = {}
    efaces = defaultdict(list)
    for fi, f in enumerate(faces):
        n = len(f)
        for j in range(n):
            a, b = f[j], f[(j + 1) % n]
            key = (a, b) if a < b else (b, a)
            if key not in edges:
                edges[key] = len(edges)
            efaces[key].append(fi)
    nf, ne = len(faces), len(edges)
    fp = np.array([X[f].mean(axis=0) for f in faces])
    ep = np.empty((ne, X.shape[1]), dtype=X.dtype)
    vfaces = defaultdict(list)
    vnbrs = defaultdict(list)
    bnb = defaultdict(list)
    for key, e in edges.items():
        a, b = key
        fs = efaces[key]
        if len(fs) == 2:
            ep[e] = (X[a] + X[b] + fp[fs[0]] + fp[fs[1]]) / 4
        else:
            ep[e] = (X[a] + X[b]) / 2
            bnb[a].append(b)
            bnb[b].append(a)
        vnbrs[a].append(b)
        vnbrs[b].append(a)
    for fi, f in enumerate(faces):
        for i in f:
            vfaces[i].append(fi)
    vp = X.copy()
    for v in range(nv):
        if v not in vfaces:
            continue
        if v in bnb:
            if len(bnb[v]) == 2:
                p, q = bnb[v]
                vp[v] = (X[p] + 6 * X[v] + X[q]) / 8
            # else: a pinch of the artificial boundary, never used
        else:
            n = len(vnbrs[v])
            Qf = fp[vfaces[v]].mean(axis=0)
            R = sum((X[v] + X[w]) / 2 for w in vnbrs[v]) / n
            vp[v] = (Qf + 2 * R + (n - 3) * X[v]) / n
    newX = np.concatenate([fp, ep, vp], axis=0)

    def E(a, b):
        return nf + edges[(a, b) if a < b else (b, a)]

    newF = []
    for fi, f in enumerate(faces):
        n = len(f)
        for j in range(n):
            c, cn, cp = f[j], f[(j + 1) % n], f[(j - 1) % n]
            newF.append([nf + ne + c, E(c, cn), fi, E(cp, c)])
    return newX, newF


def _one_ring(X, faces, target):
    """(X_sub, faces_sub, index of target in faces_sub): the target face and every face that
    shares a vertex with it, renumbered."""
    tv = set(faces[target])
    keep = [target] + [i for i, f in enumerate(faces) if i != target and tv.intersection(f)]
    used = sorted({v for i in keep for v in faces[i]})
    remap = {v: k for k, v in enumerate(used)}
    return X[used], [[remap[v] for v in faces[i]] for i in keep], 0


def _is_regular(faces, target):
    f = faces[target]
    if len(f) != 4:
        return False
    vfaces = defaultdict(list)
    for fi, g in enumerate(faces):
        for i in g:
            vfaces[i].append(fi)
    ecount = defaultdict(int)
    vn = defaultdict(set)
    for g in faces:
        n = len(g)
        for j in range(n):
            a, b = g[j], g[(j + 1) % n]
            ecount[(min(a, b), max(a, b))] += 1
            vn[a].add(b)
            vn[b].add(a)
    for c in f:
        if any(len(faces[fi]) != 4 for fi in vfaces[c]):
            return False
        boundary = any(ecount[(min(c, w), max(c, w))] == 1 for w in vn[c])
        val = len(vn[c])
        if boundary and not (val == 3 and len(vfaces[c]) == 2):
            return False
        if not boundary and not (val == 4 and len(vfaces[c]) == 4):
            return False
    return True


# child q of a quad, as the map of the parent's (s, t) to the child's: x' = R x + o
_CHILD = {0: (np.array([[2.0, 0.0], [0.0, 2.0]]), np.array([0.0, 0.0])),
          1: (np.array([[0.0, 2.0], [-2.0, 0.0]]), np.array([0.0, 2.0])),
          2: (np.array([[-2.0, 0.0], [0.0, -2.0]]), np.array([2.0, 2.0])),
          3: (np.array([[0.0, -2.0], [2.0, 0.0]]), np.array([2.0, 0.0]))}


def ptex_table(faces):
    """[(face, sub-face)] for every ptex id (quads: sub-face -1)."""
    out = []
    for fi, f in enumerate(faces):
        if len(f) == 4:
            out.append((fi, -1))
        else:
            out.extend((fi, j) for j in range(len(f)))
    return out


class ConvergedLimit:
    """Converged limit position and first derivatives of a cage (vertices, faces)."""

    def __init__(self, vertices, faces):
        self.X = np.asarray(vertices, dtype=LD)
        self.faces = [list(map(int, f)) for f in faces]
        self.ptex = ptex_table(self.faces)

    def evaluate(self, p, u, v):
        """(position (3,), du (3,), dv (3,), steps) at ptex p, (u, v), float64."""
        fi, sub = self.ptex[p]
        X, F, tgt = _one_ring(self.X, self.faces, fi)
        Jm = np.eye(2)  # (s, t) = Jm (u, v) + c
        c = np.zeros(2)
        st = np.array([u, v], dtype=np.float64)
        offset = np.zeros(3, dtype=LD)
        steps = 0
        if sub >= 0:  # n-gon sub-face j = child j of the first step, same (u, v)
            X, F = _cc_step(X, F)  # the cut-out's face 0 has children 0..n-1
            X, F, tgt = _one_ring(X, F, sub)
            steps += 1
        while not _is_regular(F, tgt):
            if steps >= MAX_STEPS:
                raise RuntimeError(f"ptex {p} ({u}, {v}): no regular patch after {steps} steps")
            ref = X[F[tgt][0]].copy()
            X = X - ref
            offset = offset + ref
            X, F = _cc_step(X, F)
            s, t = st
            q = (0 if t < 0.5 else 3) if s < 0.5 else (1 if t < 0.5 else 2)
            R, o = _CHILD[q]
            st = R @ st + o
            Jm = R @ Jm
            c = R @ c + o
            # children of the target (face 0 of the cut-out) are faces 0..3 of the new mesh
            X, F, tgt = _one_ring(X, F, q)
            steps += 1
        ref = X[F[tgt][0]].copy()
        Xc = np.asarray(X - ref, dtype=np.float64)
        offset = offset + ref
        G = oracle.regular_patch_points(Xc, F, tgt)
        s, t = st
        P = oracle.bspline_patch(G, s, t)
        Ps = oracle.bspline_patch(G, s, t, du=1)
        Pt = oracle.bspline_patch(G, s, t, dv=1)
        du = Jm[0, 0] * Ps + Jm[1, 0] * Pt
        dv = Jm[0, 1] * Ps + Jm[1, 1] * Pt
        pos = np.asarray(offset + np.asarray(P, dtype=LD), dtype=np.float64)
        return pos, du, dv, steps

    def evaluate_many(self, face, u, v):
        n = len(face)
        P = np.zeros((n, 3))
        Du = np.zeros((n, 3))
        Dv = np.zeros((n, 3))
        steps = np.zeros(n, dtype=int)
        for i in range(n):
            P[i], Du[i], Dv[i], steps[i] = self.evaluate(int(face[i]), float(u[i]), float(v[i]))
        return P, Du, Dv, steps
