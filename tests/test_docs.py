"""The documentation that is generated or promised stays in step with the code."""

from __future__ import annotations

import importlib.util
import re

from fixtures.cli import REPO


def _generator():
    spec = importlib.util.spec_from_file_location("generate_cli_reference",
                                                  REPO / "docs" / "generate_cli_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_is_up_to_date():
    gen = _generator()
    assert gen.OUT.read_text() == gen.render(), \
        "docs/cli.md is out of date: run .venv/bin/python docs/generate_cli_reference.py"


def test_readme_links_point_to_existing_files():
    text = (REPO / "README.md").read_text()
    links = re.findall(r"\]\(([^)#]+)\)", text)
    assert links
    missing = [link for link in links if not (REPO / link).exists()]
    assert missing == []


def test_readme_starts_with_setup_and_test_commands():
    block = (REPO / "README.md").read_text().split("```")[1].strip().splitlines()
    assert len(block) == 2
    assert block[0].startswith("./setup.sh && ")
    assert block[1] in (REPO / ".ci" / "run").read_text()
