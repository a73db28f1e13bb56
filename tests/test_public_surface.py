"""The public surface is declared: every module of ``handtrack`` and ``drivers`` has ``__all__``,
every name in it exists, and no public signature names a private (underscore) type.

Annotations are read as written (``from __future__ import annotations`` keeps them strings), so
``def f(x: _Cache) -> _Row`` is caught without evaluating anything.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import re
from pathlib import Path

import pytest

from fixtures.cli import REPO

PRIVATE_NAME = re.compile(r"(?<![\w])_[A-Za-z]\w*")


def module_names() -> list[str]:
    """Dotted names of every module under handtrack/ and drivers/ (packages by their __init__)."""
    names = []
    for top in ("handtrack", "drivers"):
        for path in sorted((REPO / top).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


MODULES = module_names()
IMPORTABLE = [m for m in MODULES if not m.endswith("__main__")]      # __main__ runs the CLI when imported


def private_names_in_annotations(obj) -> list[str]:
    """Underscore names used in the annotations of ``obj`` (a function, or a class: its fields,
    its constructor and its public methods)."""
    annotated = [obj]
    if inspect.isclass(obj):
        annotated = [obj.__init__] + [m for name, m in vars(obj).items()
                                      if not name.startswith("_") and inspect.isfunction(m)]
        if dataclasses.is_dataclass(obj):
            annotated.append(obj)
    found = []
    for item in annotated:
        try:
            annotations = inspect.get_annotations(item)
        except TypeError:                       # a slot wrapper (object.__init__) has none
            continue
        for text in annotations.values():
            found += PRIVATE_NAME.findall(text if isinstance(text, str) else repr(text))
    return found


def test_every_module_is_listed():
    assert "handtrack.tracking.tracker" in MODULES and "drivers.oni.reader" in MODULES
    assert len(MODULES) > 50


def test_main_module_declares_its_public_names():
    tree = ast.parse((REPO / "handtrack" / "__main__.py").read_text())
    assert any(isinstance(node, (ast.Assign, ast.AnnAssign)) and "__all__" in ast.unparse(node).split("=")[0]
               for node in tree.body)


@pytest.mark.parametrize("name", IMPORTABLE)
def test_module_declares_its_public_names(name):
    module = importlib.import_module(name)
    assert isinstance(getattr(module, "__all__", None), (list, tuple)), f"{name} has no __all__"
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert missing == [], f"{name}.__all__ names what it does not define"
    assert len(set(module.__all__)) == len(module.__all__), f"{name}.__all__ repeats a name"


@pytest.mark.parametrize("name", IMPORTABLE)
def test_public_signatures_use_no_private_types(name):
    module = importlib.import_module(name)
    offenders = {n: private_names_in_annotations(getattr(module, n)) for n in getattr(module, "__all__", ())
                 if inspect.isfunction(getattr(module, n)) or inspect.isclass(getattr(module, n))}
    assert {n: found for n, found in offenders.items() if found} == {}


def test_the_private_type_check_can_fail():
    """The checker sees a private type in a signature, a dataclass field and a public method."""
    class _Hidden:
        pass

    def leaky(x: _Hidden) -> int:
        return 0

    @dataclasses.dataclass
    class Record:
        value: _Hidden

        def method(self) -> _Hidden:
            return self.value

    assert private_names_in_annotations(leaky) == ["_Hidden"]
    assert private_names_in_annotations(Record).count("_Hidden") >= 2
    assert private_names_in_annotations(Path) == []
