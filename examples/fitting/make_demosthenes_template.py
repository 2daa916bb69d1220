"""Build the template cage for the Demosthenes demo (``ccjax fit`` with no arguments).

Procedure (deterministic, no random numbers):

1. Topology: the surface of a cube, every face an k x k grid of quads (k = 6), with the
   bottom face (-y) removed and, on each side face, the two bottom-row cells at the cube's
   vertical edges removed too. The cage is then a disk (one boundary loop) whose boundary
   has 8 corners of valence 2 (a boundary vertex in one face) and 8 boundary extraordinary
   vertices of valence 4 at the notches; the 4 top cube corners are interior vertices of
   valence 3.
2. Axis and centre: the scan's base is the planar cut bounded by its one boundary loop;
   the axis is that loop's best-fit plane normal, pointing into the bust (+y here), and the
   centre c lies on the axis through the loop's centroid, at 30 % of the bust's height.
3. Directions: every cage vertex's unit direction from the cube's centre, rotated so the
   cube's +y is the axis; its polar angle from the axis is stretched linearly so that the
   cage's boundary (polar angle ~135 degrees on the cube) lands on the mean polar angle of
   the scan's boundary loop seen from c.
4. Radius: the cage vertex is placed on the scan where the ray from c along its direction
   leaves the mesh for the last time (the outer surface; trimesh ray casting), or, where the
   ray misses, at the scan vertex closest in angle.

The limit surface of a cage whose vertices lie on the scan lies inside it; the fit does the
rest. Run from the repository root:

    .venv/bin/python examples/fitting/make_demosthenes_template.py

which rewrites ccjax/_data/scans/demosthenes_template.obj.
"""

import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[2]
SCAN = ROOT / "ccjax" / "_data" / "scans" / "demosthenes-low-res.obj"
OUT = ROOT / "ccjax" / "_data" / "scans" / "demosthenes_template.obj"


def notched_open_cube(k: int = 6):
    """Vertices (on the cube [-1, 1]^3) and quads of the notched, bottomless cube."""
    verts, index, faces = [], {}, []

    def vid(p):
        key = tuple(np.round(p, 9))
        if key not in index:
            index[key] = len(verts)
            verts.append(np.array(p, float))
        return index[key]

    # (normal axis, sign, u axis, v axis) with u x v = outward normal
    cube_faces = {"+x": (0, 1, 1, 2), "-x": (0, -1, 2, 1), "+y": (1, 1, 2, 0),
                  "-y": (1, -1, 0, 2), "+z": (2, 1, 0, 1), "-z": (2, -1, 1, 0)}
    g = np.linspace(-1, 1, k + 1)
    for name, (n, s, a, b) in cube_faces.items():
        if name == "-y":
            continue
        for i in range(k):
            for j in range(k):
                quad = []
                for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    p = np.zeros(3)
                    p[n] = s
                    p[a] = g[i + di]
                    p[b] = g[j + dj]
                    quad.append(p)
                # orientation: counter-clockwise seen from outside
                e1, e2 = quad[1] - quad[0], quad[3] - quad[0]
                if np.dot(np.cross(e1, e2), np.eye(3)[n] * s) < 0:
                    quad = quad[::-1]
                centre = np.mean(quad, axis=0)
                # notches: bottom-row cells (y < -1 + 2/k) at the cube's vertical edges
                if n != 1 and centre[1] < -1 + 2.0 / k:
                    other = [ax for ax in (0, 2) if ax != n][0]
                    if abs(centre[other]) > 1 - 2.0 / k:
                        continue
                faces.append([vid(p) for p in quad])
    return np.array(verts), faces


def scan_frame(mesh):
    edges = mesh.edges_sorted
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    bverts = np.unique(unique[counts == 1])
    loop = mesh.vertices[bverts]
    centroid = loop.mean(axis=0)
    _, _, vt = np.linalg.svd(loop - centroid)
    axis = vt[2]
    if np.dot(mesh.vertices.mean(axis=0) - centroid, axis) < 0:
        axis = -axis
    heights = (mesh.vertices - centroid) @ axis
    c = centroid + 0.3 * heights.max() * axis
    return c, axis, loop


def rotation_to(axis):
    """Rotation matrix taking +y to ``axis``."""
    y = np.array([0.0, 1.0, 0.0])
    v = np.cross(y, axis)
    s, cth = np.linalg.norm(v), float(np.dot(y, axis))
    if s < 1e-12:
        return np.eye(3) if cth > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - cth) / s ** 2)


def build(k: int = 6):
    mesh = trimesh.load(SCAN, process=False)
    cube_v, faces = notched_open_cube(k)
    c, axis, loop = scan_frame(mesh)
    R = rotation_to(axis)
    d = cube_v / np.linalg.norm(cube_v, axis=1, keepdims=True)
    polar = np.arccos(np.clip(d[:, 1], -1, 1))
    # the cage's boundary: vertices of boundary edges
    from collections import Counter
    cnt = Counter(tuple(sorted((f[i], f[(i + 1) % 4]))) for f in faces for i in range(4))
    bnd = np.unique([e for e, n in cnt.items() if n == 1])
    rel = loop - c
    scan_polar = np.arccos(np.clip((rel @ axis) / np.linalg.norm(rel, axis=1), -1, 1))
    stretch = scan_polar.mean() / polar[bnd].mean()
    polar2 = polar * stretch
    azim = np.arctan2(d[:, 0], d[:, 2])
    dirs_local = np.stack([np.sin(polar2) * np.sin(azim), np.cos(polar2),
                           np.sin(polar2) * np.cos(azim)], axis=1)
    dirs = dirs_local @ R.T
    origins = np.repeat(c[None], len(dirs), axis=0)
    locs, ray_ids, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    radius = np.full(len(dirs), np.nan)
    for rid in range(len(dirs)):
        hits = locs[ray_ids == rid]
        if len(hits):
            radius[rid] = np.max(np.linalg.norm(hits - c, axis=1))
    miss = np.isnan(radius)
    if miss.any():
        sv = mesh.vertices - c
        sr = np.linalg.norm(sv, axis=1)
        sd = sv / sr[:, None]
        for rid in np.flatnonzero(miss):
            radius[rid] = sr[np.argmax(sd @ dirs[rid])]
    verts = c + dirs * radius[:, None]
    return verts, faces


def main():
    k = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    verts, faces = build(k)
    sys.path.insert(0, str(ROOT))
    import ccjax

    cage = ccjax.Cage(verts, faces)
    topo = ccjax.analyse(cage)
    print(cage, topo.summary())
    b = topo.vertex_boundary
    print("boundary valences:", dict(zip(*np.unique(topo.vertex_valence[b], return_counts=True))))
    ccjax.write_obj(OUT, cage, overwrite=True,
                    comment="ccjax demo template cage for the Demosthenes scan "
                            "(examples/fitting/make_demosthenes_template.py)")
    print("written", OUT)


if __name__ == "__main__":
    main()
