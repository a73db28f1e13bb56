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


# ---- references by name: ``docs/<page>.md#<anchor>`` must name a real heading ------------------

ANCHOR_REF = re.compile(r"([\w./-]*\.md)((?:#[\w-]+)(?:,\s*#[\w-]+)*)")
SAME_PAGE_REF = re.compile(r"\]\(#([\w-]+)\)")


def _sources() -> list:
    """Every file whose text may cite the docs: the package, drivers, tests, benchmarks, docs, READMEs."""
    code = [p for top in ("handtrack", "drivers", "tests", "benchmarks", "docs")
            for p in (REPO / top).rglob("*.py")]
    pages = sorted((REPO / "docs").glob("*.md")) + [REPO / "README.md", REPO / "recordings" / "README.md"]
    return sorted(code) + [p for p in pages if p.exists()]


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces → hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def headings_anchors(page) -> set:
    """Anchors of every Markdown heading of ``page`` outside fenced code (repeats get -1, -2, …)."""
    anchors, seen, fenced = set(), {}, False
    for line in page.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#{1,6} ", line):
            base = github_anchor(line.lstrip("#"))
            n = seen.get(base, 0)
            seen[base] = n + 1
            anchors.add(base if n == 0 else f"{base}-{n}")
    return anchors


def _target(source, name: str):
    for candidate in (source.parent / name, REPO / name, REPO / "docs" / name):
        if candidate.is_file():
            return candidate.resolve()
    return None


def test_github_anchor_rule():
    assert github_anchor(" Camera, pixels and depth") == "camera-pixels-and-depth"
    assert github_anchor("calibration.json (version 1)") == "calibrationjson-version-1"
    assert github_anchor("Where to look: the search box") == "where-to-look-the-search-box"


def test_every_page_anchor_reference_names_a_heading():
    """``conventions.md#hand-model`` in a docstring, a link or a README resolves to a heading of that page."""
    broken, count = [], 0
    for source in _sources():
        text = source.read_text()
        refs = [(_target(source, m.group(1)), m.group(1), a)
                for m in ANCHOR_REF.finditer(text) for a in re.findall(r"#([\w-]+)", m.group(2))]
        if source.suffix == ".md":
            refs += [(source, source.name, a) for a in SAME_PAGE_REF.findall(text)]
        for page, name, anchor in refs:
            count += 1
            if page is None or anchor not in headings_anchors(page):
                broken.append(f"{source.relative_to(REPO)}: {name}#{anchor}")
    assert count > 50                    # the checker does find the references
    assert broken == []


def test_no_numbered_section_references_or_absent_pages():
    """Sections are cited by name, never by a section-sign number (numbers drift); method.md is not part of the project."""
    offenders = [f"{p.relative_to(REPO)}:{i}" for p in _sources() if p.name != "test_docs.py"
                 for i, line in enumerate(p.read_text().splitlines(), 1)
                 if "\u00a7" in line or "method.md" in line]
    assert offenders == []


def test_test_paths_named_in_the_docs_exist():
    """Docs that point at a test file (``tests/drivers/test_prefetch.py``) point at one that exists."""
    pages = sorted((REPO / "docs").glob("*.md")) + [REPO / "README.md"]
    named = {m for p in pages for m in re.findall(r"tests/[\w/]+\.py", p.read_text())}
    assert named
    assert sorted(n for n in named if not (REPO / n).exists()) == []
