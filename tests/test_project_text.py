"""The project's text points only at the repository: its files and links resolve inside it.

Every tracked text file (code, help texts, docstrings, comments, scripts, docs, records) cites
the method as ``docs/algorithm.md``, by its repository path (the documentation site's pages,
in ``docs/``, name it relative to ``docs/``). The relative links of the markdown files outside
``docs/`` (README, benchmarks, records; ``mkdocs build --strict`` checks the site's own pages)
must name files that exist, and a link to a section must name one of the file's headings. A hit
names the file, the line and the rule.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
THIS = Path(__file__).resolve()

# (rule, pattern). Case-insensitive unless the pattern sets (?-i).
BANNED: tuple[tuple[str, str], ...] = (
    ("the method cited by its repository path", r"(?<!docs/)(?<![\w/])algorithm\.md\b"),
)
# The documentation site's pages and navigation (files in docs/, mkdocs.yml) name the pages
# relative to docs/: there ``algorithm.md`` is the repository's docs/algorithm.md.
DOCS_RELATIVE_RULES = {"the method cited by its repository path"}
PATTERNS = [(rule, re.compile(p, re.IGNORECASE)) for rule, p in BANNED]
# A markdown link or image: [text](target) or ![alt](target), the target without spaces.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _tracked_files() -> list[Path]:
    """The repository's tracked files (every file but .git's, outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
        ).stdout
        return [ROOT / name for name in out.decode().split("\0") if name]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", "runs", "build", "dist", "__pycache__", ".pytest_cache", ".ruff_cache"}
        files = []
        for here, dirs, names in os.walk(ROOT):
            dirs[:] = [d for d in dirs if d not in skip and not d.endswith(".egg-info")]
            files += [Path(here) / n for n in names]
        return files


def _text(path: Path) -> str | None:
    """The file's text, or None for a binary file (an archive, an image) or a missing one."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _hits(text: str, docs_relative: bool = False) -> list[tuple[int, str, str]]:
    hits = []
    for number, line in enumerate(text.splitlines(), 1):
        for rule, pattern in PATTERNS:
            if docs_relative and rule in DOCS_RELATIVE_RULES:
                continue
            match = pattern.search(line)
            if match:
                hits.append((number, rule, match.group(0)))
    return hits


def _anchor(heading: str) -> str:
    """The section anchor a markdown renderer gives a heading (GitHub's rule)."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(text: str) -> set[str]:
    return {_anchor(m.group(1)) for m in re.finditer(r"^#{1,6} +(.+?) *#*$", text, re.M)}


def _broken_links(path: Path, text: str) -> list[str]:
    """The relative links of one markdown file that name no file or no heading of it."""
    broken = []
    for number, line in enumerate(text.splitlines(), 1):
        for target in LINK.findall(line):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
                continue
            name, _, section = target.partition("#")
            linked = (path.parent / name).resolve()
            if name and not linked.exists():
                broken.append(f"{number}: {target} (no such file)")
            elif section and (not name or linked.suffix == ".md"):
                headings = _anchors(linked.read_text(encoding="utf-8") if name else text)
                if _anchor(section) not in headings:
                    broken.append(f"{number}: {target} (no such section)")
    return broken


def test_the_patterns_catch_what_they_ban_and_spare_the_library_words():
    banned = [
        "Semantics (algorithm.md):",
    ]
    allowed = [
        "Semantics (``docs/algorithm.md``):",
        "the method is in [`docs/algorithm.md`](docs/algorithm.md)",
    ]
    for line in banned:
        assert _hits(line), line
    for line in allowed:
        assert not _hits(line), (line, _hits(line))
    # Inside docs/ the pages name each other relative to docs/.
    assert not _hits("[Algorithm](algorithm.md)", docs_relative=True)


def test_no_tracked_text_points_outside_the_repository():
    found = []
    for path in _tracked_files():
        if path.resolve() == THIS:
            continue
        text = _text(path)
        if text is None:
            continue
        relative = path.relative_to(ROOT)
        docs_relative = relative.parts[0] == "docs" or relative == Path("mkdocs.yml")
        found += [
            f"{relative}:{n}: {rule} ({word!r})" for n, rule, word in _hits(text, docs_relative)
        ]
    assert not found, "text pointing outside the repository:\n" + "\n".join(found)


def test_the_link_check_finds_missing_files_and_sections(tmp_path):
    (tmp_path / "other.md").write_text("# Other\n\n## A section\n")
    page = tmp_path / "page.md"
    text = (
        "[ok](other.md) [ok](other.md#a-section) [ok](#here) [web](https://example.org/x)\n"
        "[gone](missing.md) [no section](other.md#nowhere)\n\n## Here\n"
    )
    assert _broken_links(page, text) == [
        "2: missing.md (no such file)",
        "2: other.md#nowhere (no such section)",
    ]


def test_markdown_links_outside_the_site_resolve():
    found = []
    for path in _tracked_files():
        relative = path.relative_to(ROOT)
        if path.suffix != ".md" or relative.parts[0] == "docs":
            continue  # the site's pages: mkdocs build --strict checks their links
        text = _text(path)
        if text is None:
            continue
        found += [f"{relative}:{hit}" for hit in _broken_links(path, text)]
    assert not found, "broken links:\n" + "\n".join(found)
