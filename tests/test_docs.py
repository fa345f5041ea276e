"""The docs hold together: the README stays short, every relative link (images included) in
every tracked Markdown file reaches an existing file and, for ``#anchors``, an existing
heading (GitHub's anchor rules), and no tracked text file names a machine path."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_LIMIT = 15_000  # bytes: the README is for users; design and figures live in docs/
TEXT_SUFFIXES = (".md", ".py", ".sh", ".toml", ".json")

# [text](target) and ![alt](target); the target ends at whitespace or ')'
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~)")
INLINE_CODE = re.compile(r"`[^`\n]*`")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
# absolute machine paths: a project workplace, root's or a user's home
MACHINE_PATH = re.compile(r"(?<![\w.])(/work/|/root/|/tmp/|/home/[A-Za-z0-9_.-]+/|/Users/[A-Za-z0-9_.-]+/)")


def tracked(*suffixes: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    names = [n for n in out.stdout.decode("utf-8").split("\0") if n]
    return sorted(ROOT / n for n in names if n.endswith(suffixes) and (ROOT / n).is_file())


def prose_lines(text: str):
    """(line number, line) outside fenced code blocks, inline code removed."""
    fenced = False
    for no, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        if not fenced:
            yield no, INLINE_CODE.sub("", line)


def github_anchor(heading: str) -> str:
    """GitHub's heading id: markup dropped, lowercase, punctuation dropped, spaces -> '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links keep their text
    text = text.replace("`", "").replace("*", "").replace("~", "")
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)  # \w keeps unicode letters and digits, and '_'
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if m:
            base = github_anchor(m.group(2))
            n = seen.get(base, 0)
            out.add(base if n == 0 else f"{base}-{n}")
            seen[base] = n + 1
    return out


def link_problems(md: Path) -> list[str]:
    problems = []
    for no, line in prose_lines(md.read_text(encoding="utf-8")):
        for target in LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
                continue
            where = f"{md.relative_to(ROOT)}:{no}: {target}"
            path_part, _, anchor = target.partition("#")
            dest = md if not path_part else (md.parent / path_part).resolve()
            if path_part.startswith("/"):
                problems.append(f"{where} (absolute link)")
                continue
            if not dest.exists():
                problems.append(f"{where} (no such file)")
                continue
            if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                problems.append(f"{where} (no heading with that anchor)")
    return problems


def test_readme_is_short():
    size = (ROOT / "README.md").stat().st_size
    assert size <= README_LIMIT, f"README.md is {size} bytes; move details into docs/ (limit {README_LIMIT})"


def test_markdown_files_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in tracked(".md")}
    assert {"README.md", "docs/README.md", "docs/method.md", "docs/fidelity.md",
            "docs/performance.md", "docs/format.md", "docs/architecture.md",
            "docs/development.md"} <= names


def test_every_relative_link_resolves():
    problems = [p for md in tracked(".md") for p in link_problems(md)]
    assert not problems, "\n".join(problems)


def test_no_machine_paths_in_tracked_text():
    me = Path(__file__).resolve()
    hits = []
    for path in tracked(*TEXT_SUFFIXES):
        if path.resolve() == me:  # the pattern itself names them
            continue
        for no, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{no}: {line.strip()[:100]}")
    assert not hits, "machine paths:\n" + "\n".join(hits)


def test_docstrings_cite_the_method_inside_the_repo():
    """Code points to docs/method.md, never to a copy of the method outside the repository."""
    hits = [f"{p.relative_to(ROOT)}:{no}" for p in tracked(".py") if p.resolve() != Path(__file__).resolve()
            for no, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if "shared/docs/" in line]
    assert not hits, hits


DOC_REF = re.compile(r"docs/([\w-]+\.md)#([\w-]+)")


def test_code_references_to_docs_resolve():
    """Docstrings and comments that cite ``docs/NAME.md#anchor`` cite a real heading."""
    problems = []
    for path in tracked(".py", ".sh", ".toml"):
        if path.resolve() == Path(__file__).resolve():  # its own examples
            continue
        for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for name, anchor in DOC_REF.findall(line):
                dest = ROOT / "docs" / name
                if not dest.is_file() or anchor not in anchors(dest):
                    problems.append(f"{path.relative_to(ROOT)}:{no}: docs/{name}#{anchor}")
    assert not problems, "\n".join(problems)


# -- the checker itself: it must be able to fail ---------------------------------------------

def test_checker_catches_broken_links_and_anchors(tmp_path, monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A title\n\n## 5.1 Two-sided surfaces\n## Same\n## Same\n",
                                            encoding="utf-8")
    md = tmp_path / "README.md"
    md.write_text("[ok](docs/a.md#51-two-sided-surfaces) [ok](docs/a.md#same-1) "
                  "![img](docs/missing.png) [bad](docs/a.md#two-sided-surfaces) [x](https://example.com)\n"
                  "```\n[in code](nowhere.md)\n```\n`[inline](nowhere.md)`\n[self](#nope)\n",
                  encoding="utf-8")
    problems = link_problems(md)
    assert len(problems) == 3, problems
    assert "docs/missing.png (no such file)" in problems[0]
    assert "#two-sided-surfaces (no heading" in problems[1]
    assert "#nope (no heading" in problems[2]


@pytest.mark.parametrize("heading, anchor", [
    ("5.1 Two-sided surfaces", "51-two-sided-surfaces"),
    ("Where the −21 % comes from", "where-the-21--comes-from"),
    ("Every benchmark (bench/run.py)", "every-benchmark-benchrunpy"),
    ("Sidecar `.a3t` (format version 1)", "sidecar-a3t-format-version-1"),
    ("scene.json", "scenejson"),
])
def test_github_anchor_rules(heading, anchor):
    assert github_anchor(heading) == anchor


def test_machine_path_pattern():
    assert MACHINE_PATH.search("see /work/shared/docs/method.md")
    assert MACHINE_PATH.search("/root/.cache")
    assert MACHINE_PATH.search("--out /tmp/w/t")
    assert MACHINE_PATH.search("/home/alice/x")
    assert not MACHINE_PATH.search("../shared/data/real and docs/method.md")
