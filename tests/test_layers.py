"""The package's layers import only downward (README, "Architecture").

Every import statement of every module under ccjax/ is parsed (with ``ast``: module-level and
function-level imports alike, ``TYPE_CHECKING`` blocks included), so a lazy import does not
hide a dependency.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ccjax"

#: the layers, bottom first; a module may import its own subpackage and the layers below
LAYERS = {
    "_errors": 0,
    "_version": 0,
    "_mesh": 1,        # host NumPy: cages, files, topology, refinement, walks
    "_eigen": 2,       # configurations, decompositions, the eigenbasis tables
    "_eval": 3,        # the plan, the engine, its kernels, Surface
    "_apps": 4,        # project, curvature, scatter, tessellate, bake
    "_integrals": 4,   # quadrature and integrals (beside _apps: neither imports the other)
    "_fit": 5,         # fitting (uses _apps.project)
    "_cli": 6,         # the command line
    "": 7,             # ccjax/__init__.py, __main__.py: the public facade
}
#: layers that never import JAX (nor the libraries built on it)
NO_JAX = ("_errors", "_version", "_mesh", "_eigen")
#: compiled extension modules (no source to parse)
EXTENSIONS = {"ccjax._eval._native"}
JAX_LIBRARIES = {"jax", "jaxlib", "equinox", "optimistix", "lineax"}
#: the only upward imports, each in the one place it may be: Surface's deprecated forwarding
#: methods (one release; remove them with the methods) and the type-only imports of their
#: results; (module, target, where), where = the enclosing function or "TYPE_CHECKING"
ALLOWED_UP = {("ccjax._eval.surface", "ccjax._apps.project", "Surface.project"),
              ("ccjax._eval.surface", "ccjax._apps.curvature", "Surface.curvature"),
              ("ccjax._eval.surface", "ccjax._apps.tessellate", "Surface.tessellate"),
              ("ccjax._eval.surface", "ccjax._apps.scatter", "Surface.scatter"),
              ("ccjax._eval.surface", "ccjax._apps.project", "TYPE_CHECKING"),
              ("ccjax._eval.surface", "ccjax._apps.curvature", "TYPE_CHECKING"),
              ("ccjax._eval.surface", "ccjax._apps.scatter", "TYPE_CHECKING")}


def _modules():
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_pkg)
    return out


MODULES = _modules()


def _imports(name):
    """(target module, line, where) for every ccjax module ``name`` imports (where: the
    enclosing function, ``Class.method``, "TYPE_CHECKING" for a type-only block, or None at
    module level), and the set of top-level third-party packages it imports."""
    path, is_pkg = MODULES[name]
    tree = ast.parse(path.read_text(), str(path))
    targets, external = [], set()

    def visit(node, where):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                inner = child.name if where in (None, "TYPE_CHECKING") else f"{where}.{child.name}"
                visit(child, inner)
            elif isinstance(child, ast.ClassDef):
                visit(child, child.name if where is None else f"{where}.{child.name}")
            elif (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                  and child.test.id == "TYPE_CHECKING"):
                for stmt in child.body:
                    visit(ast.Module(body=[stmt], type_ignores=[]), where or "TYPE_CHECKING")
                for stmt in child.orelse:
                    visit(ast.Module(body=[stmt], type_ignores=[]), where)
            else:
                record(child, where)
                visit(child, where)

    def record(node, where):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "ccjax":
                    targets.append((_longest_module(alias.name), node.lineno, where))
                else:
                    external.add(alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                base = node.module
                if base.split(".")[0] != "ccjax":
                    external.add(base.split(".")[0])
                    return
            else:
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[:len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([node.module] if node.module else []))
            for alias in node.names:  # ``from . import x`` imports the module x
                full = f"{base}.{alias.name}"
                if full in EXTENSIONS:
                    continue
                targets.append((full if full in MODULES else _longest_module(base), node.lineno,
                                where))

    visit(tree, None)
    return targets, external


def _longest_module(dotted):
    parts = dotted.split(".")
    while ".".join(parts) not in MODULES:
        parts.pop()
    return ".".join(parts)


def _layer(name):
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else ""


GRAPH = {name: _imports(name) for name in MODULES}


def test_every_module_belongs_to_a_layer():
    loose = [n for n in MODULES if _layer(n) == "" and n not in ("ccjax", "ccjax.__main__")]
    assert not loose, f"modules outside the layers {sorted(LAYERS)}: {loose}"


def test_imports_go_down():
    bad = []
    for name, (targets, _) in GRAPH.items():
        mine = _layer(name)
        for target, line, where in targets:
            theirs = _layer(target)
            if theirs == mine or (name, target, where) in ALLOWED_UP:
                continue
            if LAYERS[theirs] >= LAYERS[mine]:
                bad.append(f"{MODULES[name][0].relative_to(PACKAGE.parent)}:{line}: "
                           f"{name} ({mine or 'facade'}) imports {target} ({theirs or 'facade'})")
    assert not bad, "imports up or sideways:\n" + "\n".join(bad)


@pytest.mark.parametrize("layer", NO_JAX)
def test_host_layers_never_import_jax(layer):
    bad = {name: sorted(ext & JAX_LIBRARIES) for name, (_, ext) in GRAPH.items()
           if _layer(name) == layer and ext & JAX_LIBRARIES}
    assert not bad, f"{layer} must stay host NumPy: {bad}"


def test_no_import_cycles():
    # the allowed upward imports are left out: a cycle across layers needs an upward edge, and
    # those few are the deprecated forwarders (their targets import Surface back for type hints)
    edges = {n: {t for t, _, w in GRAPH[n][0]
                 if t != n and t in MODULES and (n, t, w) not in ALLOWED_UP} for n in MODULES}
    # the facade's lazy __getattr__ is not an import; a package's __init__ importing its own
    # submodules is (and a submodule importing its package's __init__ then is a cycle)
    state, stack, cycles = {}, [], []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges[n]):
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(edges):
        if n not in state:
            visit(n)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_lazy_and_relative_imports():
    """The parser resolves a function-level relative import (the kind that hid the old
    cycles) to its module."""
    targets = {(t, w) for t, _, w in GRAPH["ccjax._eval.surface"][0]}
    assert {("ccjax._apps.project", "Surface.project"), ("ccjax._mesh.checks", None),
            ("ccjax._eval.plan", None), ("ccjax._apps.scatter", "TYPE_CHECKING")} <= targets
