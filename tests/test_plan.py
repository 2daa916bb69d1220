"""The linear-time patch plan against the old per-face builder (tests/plan_reference.py).

Every output the evaluator, the integrals and the fast path read must come out identical: the
same leaves in the same order, the same rows of M (same order, same values, to the bit) and the
same lookup grid.
"""


import numpy as np
import pytest

import corpus
import plan_reference
from ccjax import Cage, CageError, analyse, refine
from ccjax._eval.plan import PatchPlan



def grid_with_evs(n=40, m=None):
    """An n x m quad grid with extraordinary vertices and n-gons in the interior and on the
    boundary: two quad pairs merged into hexagons (valence-3 vertices), two quads split into
    triangles (valence 5), one hexagon and one split on the boundary, and a boundary vertex
    whose two faces are merged (a valence-2 boundary vertex turned into a pentagon corner)."""
    m = n if m is None else m
    vid = lambda i, j: j * (n + 1) + i                                           # noqa: E731
    V = np.array([[i, j, 0.0] for j in range(m + 1) for i in range(n + 1)])
    quads = {(i, j): [vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
             for j in range(m) for i in range(n)}
    faces = []
    for i, j in ((n // 4, m // 4), (n // 2, 3 * m // 4), (n // 2, 0)):  # hexagons
        a, b = quads.pop((i, j)), quads.pop((i + 1, j))
        faces.append([a[0], a[1], b[1], b[2], a[2], a[3]])
    for i, j in ((3 * n // 4, m // 4), (n // 4, 3 * m // 4), (0, m // 2)):  # triangle pairs
        a, b, c, d = quads.pop((i, j))
        faces += [[a, b, c], [a, c, d]]
    faces += list(quads.values())
    return Cage(V, faces)


def _corpus():
    out = [(c.name, Cage(c.vertices, c.faces)) for c in corpus.valid_cases() if c.name != "interior_valence2"]
    for name in ("torus", "tube", "spot"):
        c = corpus.case(name)
        if c is not None:
            out.append((name, Cage(c.vertices, c.faces)))
    out.append(("spot_data", Cage(*corpus.read_obj(corpus.SPOT_PATH))))
    out.append(("spot_data_refined", refine(Cage(*corpus.read_obj(corpus.SPOT_PATH)), 1).cage))
    out.append(("grid_evs", grid_with_evs(40)))
    out.append(("grid_evs_refined", refine(grid_with_evs(12, 9), 1).cage))
    return out


CORPUS = _corpus()


def assert_same_plan(new, old):
    assert len(new.leaves) == len(old.leaves)
    for name in ("leaf_kind", "leaf_A", "leaf_b", "leaf_index", "reg_idx", "eig_idx", "eig_cfg", "lookup"):
        a, b = getattr(new, name), getattr(old, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert new.config_keys == old.config_keys and new.configs == old.configs
    assert new.kmax == old.kmax and new.depth == old.depth
    assert [t.K for t in new.tables] == [t.K for t in old.tables]
    assert new.M.shape == old.M.shape
    assert (new.M != old.M).nnz == 0  # same rows, same order, bit for bit
    for k in range(len(old.leaves)):
        a, b = new.leaves[k], old.leaves[k]
        assert a["kind"] == b["kind"] and a.get("cfg") == b.get("cfg")
        np.testing.assert_array_equal(a["idx"], b["idx"])


@pytest.mark.parametrize("name, cage", CORPUS, ids=[n for n, _ in CORPUS])
def test_plan_equals_the_reference_builder(name, cage):
    topo = analyse(cage)
    assert_same_plan(PatchPlan(cage, topo), plan_reference.PatchPlan(cage, topo))


def test_only_the_faces_around_the_irregular_ones_are_refined():
    """A big grid with a few n-gons: the refined levels cover a few hundred faces, not the cage."""
    cage = grid_with_evs(60)
    plan = PatchPlan(cage)
    assert len(plan.levels) == 3  # the hexagons' corner sub-faces are refined once more
    assert 0 < plan.levels[1].topo.num_faces < cage.num_faces


def test_interior_valence2_is_refused_as_before():
    c = corpus.interior_valence2()
    cage = Cage(c.vertices, c.faces)
    with pytest.raises(CageError) as new:
        PatchPlan(cage)
    with pytest.raises(CageError) as old:
        plan_reference.PatchPlan(cage)
    assert str(new.value) == str(old.value)


def test_the_lookup_quadtree_finds_the_same_leaves(monkeypatch):
    """Below the top lookup grid the leaves are found through a quadtree (plans deeper than
    LOOKUP_TOP): with the top grid cut to one cell per ptex face, every query of either
    kernel finds the same leaf and the same numbers, and ``locate`` the same leaves."""
    import ccjax
    from ccjax._eval import plan as plan_mod

    cage = refine(grid_with_evs(8, 6), 1).cage  # n-gon children: depth 2 around the EVs
    rng = np.random.default_rng(0)
    P = ccjax.analyse(cage).num_ptex
    f, u, v = rng.integers(0, P, 500), rng.random(500), rng.random(500)
    u[:40], v[40:80] = 0.0, 1.0
    flat = {b: ccjax.Surface(cage, backend=b) for b in ("xla", "native")}
    monkeypatch.setattr(plan_mod, "LOOKUP_TOP", 0)
    tree = {b: ccjax.Surface(cage, backend=b) for b in ("xla", "native")}
    assert tree["xla"].plan.lookup.shape[1:] == (1, 1) and tree["xla"].plan.lookup_tree.size
    assert flat["xla"].plan.depth >= 1
    np.testing.assert_array_equal(tree["xla"].plan.locate(f, u, v), flat["xla"].plan.locate(f, u, v))
    for b in flat:
        if b == "native" and not ccjax.backend_info()["native_built"]:
            continue
        a = flat[b].evaluate(f, u, v, order=2)
        t = tree[b].evaluate(f, u, v, order=2)
        for k in ("position", "du", "dv", "duu", "duv", "dvv"):
            np.testing.assert_array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(t, k)))
