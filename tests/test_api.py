"""The public API's shape: every exported name documented and type-hinted, the exceptions
exported, the version from the package metadata, the package marked typed."""

import importlib.metadata
import inspect
from pathlib import Path

import pytest

import ccjax

PUBLIC = sorted(n for n in ccjax.__all__ if n != "__version__")


def _own_methods(cls):
    for name, fn in inspect.getmembers(cls, inspect.isfunction):
        if (name.startswith("_") and name != "__init__") or not fn.__module__.startswith("ccjax"):
            continue
        yield name, fn


def _missing_hints(fn, method=False):
    sig = inspect.signature(fn)
    out = [p for p, v in sig.parameters.items()
           if v.annotation is inspect.Parameter.empty and not (method and p in ("self", "cls"))
           and v.kind not in (v.VAR_POSITIONAL, v.VAR_KEYWORD)]
    if sig.return_annotation is inspect.Signature.empty and fn.__name__ != "__init__":
        out.append("return")
    return out


@pytest.mark.parametrize("name", PUBLIC)
def test_public_names_are_documented_and_typed(name):
    obj = getattr(ccjax, name)
    assert inspect.getdoc(obj), f"ccjax.{name} has no docstring"
    if inspect.isfunction(obj):
        assert not _missing_hints(obj), f"ccjax.{name}: no type hint for {_missing_hints(obj)}"
    elif inspect.isclass(obj):
        for mname, fn in _own_methods(obj):
            missing = _missing_hints(fn, method=True)
            assert not missing, f"ccjax.{name}.{mname}: no type hint for {missing}"


def test_every_exception_is_exported():
    import ccjax._errors as errors

    ours = {n for n, o in vars(errors).items() if inspect.isclass(o) and issubclass(o, Exception)}
    assert ours <= set(ccjax.__all__), sorted(ours - set(ccjax.__all__))
    assert issubclass(ccjax.TagError, ccjax.CageError)


def test_version_and_typed_marker():
    assert ccjax.__version__ == importlib.metadata.version("ccjax")
    assert (Path(ccjax.__file__).parent / "py.typed").is_file()


def test_annotations_are_evaluated_at_definition():
    """No module postpones its annotations (``from __future__ import annotations`` turns
    every hint into a string, which runtime checkers such as jaxtyping cannot check); names
    known only to type checkers are quoted where they are used."""
    root = Path(ccjax.__file__).parent
    postponed = [str(p.relative_to(root)) for p in root.rglob("*.py")
                 if "from __future__ import annotations" in p.read_text()]
    assert not postponed, postponed
