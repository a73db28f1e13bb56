"""The package layout is the data flow: a module imports only from its own layer or the layers below.

Read statically (every ``import`` in every module, including those inside functions), so a
lazy import cannot hide an arrow that runs back up.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# bottom to top; a module may import from its own layer and any layer listed before it
LAYERS: tuple[tuple[str, ...], ...] = (
    ("drivers",),
    ("handtrack", "handtrack.errors"),          # the package root holds __version__ only
    ("handtrack.model",),
    ("handtrack.detect",),
    ("handtrack.calib",),
    ("handtrack.filter",),
    ("handtrack.tracking",),
    ("handtrack.io",),
    ("handtrack.report", "handtrack.synth"),
    ("handtrack.commands", "handtrack.cli", "handtrack.__main__", "handtrack.api"),
)


def layer_of(module: str) -> int | None:
    best, best_len = None, -1
    for rank, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best_len:
                best, best_len = rank, len(p)
    return best


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            # `from handtrack import report` imports the subpackage
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names
                    if (REPO / node.module.replace(".", "/") / a.name).is_dir()]
    return out


def source_files() -> list[Path]:
    return sorted(p for top in ("handtrack", "drivers") for p in (REPO / top).rglob("*.py"))


def test_every_module_belongs_to_a_layer():
    assert [module_name(p) for p in source_files() if layer_of(module_name(p)) is None] == []


@pytest.mark.parametrize("path", source_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_no_import_runs_back_up(path: Path):
    own = layer_of(module_name(path))
    upward = [f"line {line}: {name}" for line, name in imports_of(path)
              if (rank := layer_of(name)) is not None and rank > own]
    assert upward == [], f"{module_name(path)} (layer {own}) imports from a higher layer"


def test_the_checker_sees_a_lazy_upward_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from handtrack.tracking.tracker import Tracker\n")
    assert [name for _, name in imports_of(probe)] == ["handtrack.tracking.tracker"]
    assert layer_of("handtrack.tracking.tracker") > layer_of("handtrack.model.camera")
