"""The documentation against the code: docstring cross-references resolve, every public class
and function says what it is for, and the README's Python quickstart runs as written."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import tactinsert

README = Path(__file__).resolve().parents[1] / "README.md"
# a fully qualified name in a docstring: ``tactinsert.a.b`` or `tactinsert.a.b`
REFERENCE = re.compile(r"`{1,2}(tactinsert(?:\.[A-Za-z_]\w*)+)(?:\(\))?`{1,2}")


def _modules() -> list[object]:
    names = [tactinsert.__name__]  # not __main__ (it runs the CLI) nor private modules
    walk = pkgutil.walk_packages(tactinsert.__path__, "tactinsert.")
    names += [m.name for m in walk if not m.name.rsplit(".", 1)[-1].startswith("_")]
    return [importlib.import_module(n) for n in sorted(names)]


MODULES = _modules()


def _documented(module: object):
    """(qualified name, object) of the module, its public classes and functions defined in it,
    and the classes' public methods."""
    yield module.__name__, module
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isclass(obj) or inspect.isfunction(obj):
            yield f"{module.__name__}.{name}", obj
        if inspect.isclass(obj):
            for meth_name, meth in vars(obj).items():
                if meth_name.startswith("_"):
                    continue
                if inspect.isfunction(meth) or isinstance(meth, (property, classmethod)):
                    yield f"{module.__name__}.{name}.{meth_name}", meth


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                # a dataclass field without a default is an annotation, not an attribute
                fields = getattr(obj, "__dataclass_fields__", {})
                if attr not in fields:
                    return False
                return i == len(parts) - 1 or attr == parts[-1]
            obj = getattr(obj, attr)
        return True
    return False


def test_docstring_references_resolve() -> None:
    broken = []
    for module in MODULES:
        for qualname, obj in _documented(module):
            doc = inspect.getdoc(obj) or ""
            broken += [f"{qualname}: {ref}" for ref in REFERENCE.findall(doc) if not _resolves(ref)]
    assert not broken, "docstrings name what does not exist:\n" + "\n".join(broken)


def test_public_classes_and_functions_have_docstrings() -> None:
    missing = []
    for module in MODULES:
        for qualname, obj in _documented(module):
            target = obj.fget if isinstance(obj, property) else obj
            target = target.__func__ if isinstance(target, classmethod) else target
            if not (getattr(target, "__doc__", None) or "").strip():
                missing.append(qualname)
            elif inspect.isclass(obj) and obj.__doc__ == inspect.getdoc(object):
                missing.append(qualname)
    assert not missing, "public names without a docstring:\n" + "\n".join(missing)


def _readme_python_blocks() -> list[str]:
    text = README.read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)


def test_readme_quickstart_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _readme_python_blocks()
    assert blocks, f"no ```python block in {README}"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, str(README), "exec"), {"__name__": "readme"})


DOCS = [README, *sorted((README.parent / "docs").glob("*.md"))]
# a name relative to the package in the docs' prose: `sim.robot.DescentConfig`
SUBPACKAGES = "sim|tactile|envs|agents|training|evaluation|reproduction|analysis|commands"
RELATIVE = re.compile(r"`((?:" + SUBPACKAGES + r")(?:\.[A-Za-z_]\w*)+)(?:\(\))?`")
# ``from tactinsert.a import b, c`` in a code block
IMPORT = re.compile(r"^\s*(?:#.*?)?from (tactinsert(?:\.\w+)*) import ([\w, ]+)", re.MULTILINE)


def test_names_in_the_markdown_docs_exist() -> None:
    broken = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for ref in REFERENCE.findall(text):
            if not _resolves(ref):
                broken.append(f"{path.name}: {ref}")
        for ref in RELATIVE.findall(text):
            if not _resolves(f"tactinsert.{ref}"):
                broken.append(f"{path.name}: {ref}")
        for module, names in IMPORT.findall(text):
            for name in (n.strip() for n in names.split(",")):
                if name and not _resolves(f"{module}.{name}"):
                    broken.append(f"{path.name}: from {module} import {name}")
    assert not broken, "the docs name what does not exist:\n" + "\n".join(broken)
