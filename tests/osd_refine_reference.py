"""OpenSubdiv refinement references for the sharp-feature tests (issue 16).

``python tests/osd_refine_reference.py [SHAPE ...]`` runs ``benchmarks/opensubdiv/osd_refine``
(build it with ``sh benchmarks/opensubdiv/build.sh``) on OpenSubdiv regression shapes from
``../shared/reference/opensubdiv_shapes`` and stores levels 1..3 in
``tests/data/osd_refine/SHAPE.npz``: ``points{L}`` (V_L, 3) float64, ``faces{L}`` (F_L, 4)
int32 face-vertex lists, ``holes{L}`` (F_L,) bool, as OpenSubdiv orders them.

The comparison helpers here map OpenSubdiv's level-L vertices onto ccjax's: both number
the child quads of a face in corner order and both put face points first, in face order
(ccjax always; the harness asks OpenSubdiv for it). OpenSubdiv starts child quad j at its
j-th vertex, ccjax at the vertex point, so each OpenSubdiv quad is rotated to put the face
point where ccjax has it (third); the face-vertex lists then give the vertex
correspondence, checked to be one-to-one.
"""

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "benchmarks" / "opensubdiv" / "osd_refine"
SHAPES = ROOT.parent / "shared" / "reference" / "opensubdiv_shapes"
DATA = Path(__file__).resolve().parent / "data" / "osd_refine"
LEVELS = (1, 2, 3)

#: the stored shapes and what each covers
STORED = {
    "catmark_cube_creases1": "semi-sharp creases 0.1..5 (fractional), closed",
    "catmark_cube_corner3": "a semi-sharp corner",
    "catmark_cubes_semisharp": "semi-sharp creases and corners meeting",
    "catmark_cubes_infsharp": "infinitely sharp creases and a corner",
    "catmark_dart_edgecorner": "darts (open crease ends), edge_and_corner (1)",
    "catmark_dart_edgeonly": "darts, edge_only (2)",
    "catmark_edgenone": "boundary rule none (0) with sharp boundary edges and a corner",
    "catmark_hole_test2": "a hole and a crease, edge_and_corner",
    "catmark_hole_test4": "a hole at the boundary",
    "catmark_pyramid_creases1": "triangles, creases and corners",
    "catmark_tent_creases1": "boundary creases and a corner, edge_and_corner",
    "catmark_chaikin1": "Chaikin crease method: semi-sharp creases meeting at vertices",
    "catmark_chaikin2": "Chaikin crease method, fewer creases",
}


def run_harness(obj, level):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.txt"
        subprocess.run([str(HARNESS), str(obj), str(level), str(out)], check=True)
        lines = out.read_text().splitlines()
    nv, nf = map(int, lines[0].split())
    points = np.array([list(map(float, l.split())) for l in lines[1:1 + nv]]).reshape(-1, 3)
    faces, holes = [], []
    for l in lines[1 + nv:1 + nv + nf]:
        p = l.split()
        n = int(p[0])
        faces.append(list(map(int, p[1:1 + n])))
        holes.append(len(p) > 1 + n and p[1 + n] == "hole")
    return points, np.array(faces, np.int32), np.array(holes, bool)


def harness_levels(obj):
    """OpenSubdiv's refinement of ``obj`` at every level of LEVELS, as a stored .npz holds it."""
    ref = {}
    for level in LEVELS:
        points, faces, holes = run_harness(obj, level)
        ref.update({f"points{level}": points, f"faces{level}": faces, f"holes{level}": holes})
    return ref


def _matched_level(our_faces, osd_faces, child_of, face_point):
    """Level correspondence: ``child_of`` (F,) the OpenSubdiv face of every ccjax face,
    ``face_point`` (F,) the OpenSubdiv id of its face point (ccjax's third vertex; faces come
    first, so it is the OpenSubdiv id of the parent face); returns (shift, m): OpenSubdiv
    corner (j + shift) % 4 of face child_of[k] is ccjax corner j of face k, and the vertex
    map m (osd vertex m[i] = ccjax vertex i), checked to be one-to-one."""
    osd = np.asarray(osd_faces)[child_of]
    at = osd == np.asarray(face_point)[:, None]
    if not np.all(at.sum(axis=1) == 1):
        raise AssertionError("a face point is not where it should be")
    shift = (np.argmax(at, axis=1) - 2) % 4
    osd = np.take_along_axis(osd, (np.arange(4)[None, :] + shift[:, None]) % 4, axis=1)
    ours = our_faces.reshape(-1)
    m = np.full(ours.max() + 1, -1, np.int64)
    m[ours] = osd.reshape(-1)
    if np.any(m[ours] != osd.reshape(-1)) or np.unique(m).size != m.size or np.any(m < 0):
        raise AssertionError("the face-vertex lists do not give a one-to-one vertex map")
    return shift, m


def compare(cage, ref, level):
    """max |ccjax - OpenSubdiv| / bounding-box diagonal at ``level``, vertex for vertex, and
    whether the holes agree. Faces are matched level by level: the children of a face are
    listed in corner order by both, from corners that correspond through the parent's
    rotation."""
    import ccjax

    r = ccjax.refine(cage, level)
    fine = r.cage
    parent_of = shift = None
    child_of = np.arange(cage.face_offsets[-1])  # level 1: the same ids (corner order)
    face_point = r.topologies[0].corner_face
    for lv in range(1, level + 1):
        if lv > 1:  # our child 4k + j is OpenSubdiv's 4 k' + (j + shift_k) % 4
            k = np.repeat(np.arange(len(parent_of)), 4)
            j = np.tile(np.arange(4), len(parent_of))
            child_of = 4 * parent_of[k] + (j + shift[k]) % 4
            face_point = parent_of[k]
        our_faces = (r.topologies[lv].face_vertices if lv < level else
                     fine.face_vertices).reshape(-1, 4)
        if len(child_of) != len(ref[f"faces{lv}"]):
            raise AssertionError(f"level {lv}: {len(child_of)} faces, OpenSubdiv has "
                                 f"{len(ref[f'faces{lv}'])}")
        shift, m = _matched_level(our_faces, ref[f"faces{lv}"], child_of, face_point)
        parent_of = child_of
    pts = ref[f"points{level}"][m]
    v = np.asarray(cage.vertices)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    err = float(np.max(np.abs(np.asarray(fine.vertices) - pts)) / diag)
    ours_holes = np.zeros(fine.num_faces, bool)
    ours_holes[fine.tags.holes] = True
    return err, bool(np.array_equal(ours_holes, ref[f"holes{level}"][child_of]))


def float32_sharpness(cage):
    """The cage with its sharpness rounded to float32, as OpenSubdiv stores it."""
    t = cage.tags
    return cage.with_tags(crease_sharpness=t.crease_sharpness.astype(np.float32).astype(float),
                          corner_sharpness=t.corner_sharpness.astype(np.float32).astype(float),
                          creases=t.creases, corners=t.corners)


def main(names):
    DATA.mkdir(parents=True, exist_ok=True)
    for name in names or STORED:
        arrays = harness_levels(SHAPES / f"{name}.obj")
        np.savez_compressed(DATA / f"{name}.npz", **arrays)
        sizes = ", ".join(f"L{lv} {len(arrays['points%d' % lv])} points" for lv in LEVELS)
        print(f"{name}: {sizes}")


if __name__ == "__main__":
    main(sys.argv[1:])
