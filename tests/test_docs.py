"""The project documents its conventions in docs/design.md, and its files cite only that.

Two checks over the package, the configs, the docs, the tests and the README:

- no file cites design notes kept outside the project (the upper-case name of design.md);
- every citation ``docs/design.md, <Section>`` names a heading of docs/design.md, written
  exactly as the heading reads. A numbered subsection can also be cited by number after its
  parent heading (``Statistics 2`` or ``Statistics 1–3``). The section name must stay on the
  line of ``docs/design.md,`` and ends at one of ``) ] ; , . : — " `` or at the end of the line.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DESIGN_DOC = ROOT / "docs" / "design.md"
SCANNED = ("torchstereo", "conf", "docs", "tests", "README.md")
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".txt", ".rst", ".toml", ".cfg", ".sh", ".ipynb"}

# Built from pieces so that this file does not itself match.
OLD_NOTES = re.compile(r"\b" + "DES" + r"IGN\b")
CITATION = re.compile(r"docs/design\.md,[ \t]*[\"“`]?(?P<section>[^\n\"”`)\];,.:—]*)")
HEADING = re.compile(r"^(?P<level>#{1,6})\s+(?P<text>.+?)\s*#*\s*$")
NUMBERED = re.compile(r"^(?P<number>\d+)\.\s+(?P<name>.+)$")
BY_NUMBER = re.compile(r"^(?P<parent>.+?)\s+(?P<first>\d+)(?:\s*[–-]\s*(?P<last>\d+))?$")


def text_files() -> list[Path]:
    """Every text file under the scanned folders (caches and binary figures left out)."""
    files = []
    for name in SCANNED:
        path = ROOT / name
        if path.is_file():
            files.append(path)
        elif path.is_dir():
            files.extend(
                p
                for p in sorted(path.rglob("*"))
                if p.is_file() and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts
            )
    return files


def headings(markdown: str) -> tuple[set[str], dict[str, set[int]]]:
    """Heading names of a markdown text, and the numbers of each heading's numbered children.

    A heading ``### 2. Known mean difference`` is known as ``Known mean difference`` and also
    as number 2 of the closest heading above it of a higher level.
    """
    names: set[str] = set()
    numbered: dict[str, set[int]] = {}
    parents: dict[int, str] = {}
    fenced = False
    for line in markdown.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        match = None if fenced else HEADING.match(line)
        if match is None:
            continue
        level, text = len(match["level"]), match["text"]
        names.add(text)
        number = NUMBERED.match(text)
        if number is not None:
            names.add(number["name"])
            parent = next((parents[k] for k in range(level - 1, 0, -1) if k in parents), None)
            if parent is not None:
                numbered.setdefault(parent, set()).add(int(number["number"]))
        parents = {k: v for k, v in parents.items() if k < level}
        parents[level] = number["name"] if number is not None else text
    return names, numbered


def resolves(section: str, names: set[str], numbered: dict[str, set[int]]) -> bool:
    """Whether ``section`` names a heading, or numbered subsections that exist."""
    section = section.strip()
    if section in names:
        return True
    match = BY_NUMBER.match(section)
    if match is None or match["parent"] not in names:
        return False
    first = int(match["first"])
    last = int(match["last"]) if match["last"] else first
    wanted = set(range(first, last + 1))
    return first <= last and wanted <= numbered.get(match["parent"], set())


def bad_citations(text: str, names: set[str], numbered: dict[str, set[int]]) -> list[str]:
    """The cited sections of ``text`` that do not resolve, as ``line N: section``."""
    out = []
    for match in CITATION.finditer(text):
        if not resolves(match["section"], names, numbered):
            line = text.count("\n", 0, match.start()) + 1
            out.append(f"line {line}: {match['section'].strip()!r}")
    return out


def test_design_document_has_the_sections_the_code_relies_on():
    names, numbered = headings(DESIGN_DOC.read_text(encoding="utf-8"))
    assert {
        "Pipeline",
        "Observers",
        "Code layout",
        "Geometry conventions",
        "Rendering",
        "Display",
        "Readout",
        "Units",
        "Reproducibility",
        "Statistics",
        "Known mean difference",
        "Unknown means",
        "Streaming moments",
        "Backgrounds",
        "Lumpy",
        "Paired gain intervals",
        "Intervals for non-Gaussian images",
        "Results file",
    } <= names
    assert numbered["Statistics"] == {1, 2, 3, 4, 5, 6, 7, 8, 9}


def test_the_citation_checker_accepts_headings_and_numbers_and_nothing_else():
    names, numbered = headings(
        "# Doc\n## Units\n## Statistics\n### Notation\n### 1. First\n### 2. Second\n"
        "```\n## Not a heading\n```\n"
    )
    good = (
        "(docs/design.md, Units). docs/design.md, Statistics: docs/design.md, Second;\n"
        "docs/design.md, Statistics 2. docs/design.md, Statistics 1–2) "
        'docs/design.md, "Units" docs/design.md, Notation — more\n'
    )
    assert bad_citations(good, names, numbered) == []
    bad = (
        "docs/design.md, Unit\ndocs/design.md, Statistics 3\ndocs/design.md, Statistics 2–3\n"
        "docs/design.md, Not a heading\ndocs/design.md, Units and more\ndocs/design.md,\n"
    )
    assert len(bad_citations(bad, names, numbered)) == 6


def test_no_file_cites_the_old_design_notes():
    offenders = []
    for path in text_files():
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if OLD_NOTES.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, "cite docs/design.md instead:\n" + "\n".join(offenders)


def test_every_design_citation_names_an_existing_heading():
    names, numbered = headings(DESIGN_DOC.read_text(encoding="utf-8"))
    problems = []
    for path in text_files():
        if path in (DESIGN_DOC, Path(__file__).resolve()):
            continue  # the document explains the citation form; this file tests the checker
        for problem in bad_citations(path.read_text(encoding="utf-8"), names, numbered):
            problems.append(f"{path.relative_to(ROOT)} {problem}")
    assert not problems, (
        "these docs/design.md citations name no heading of docs/design.md:\n" + "\n".join(problems)
    )
