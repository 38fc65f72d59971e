"""The documentation points only at things that exist (fast; no processes).

Checked in README.md, CHANGELOG.md, docs/*.md and every package's README.md:
- every relative Markdown link ``[text](path)`` resolves to a file or directory of the tree,
  and a ``#fragment`` to a heading of the Markdown file it names;
- every backticked repository path (```docs/X.md```, ```flight/README.md```,
  ```config/sim.toml```, ```tests/test_lint.py:12```) exists; in a package's README a bare
  module name (```node.py```) is looked up in that package. Paths the project writes at run
  time (listed in .gitignore: ``recordings/``, ``config/keys/``) and placeholders
  (``<file>``, ``*``) are not files to check.
And nothing in the tree names the shared design file outside the repository.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ["common", "flight", "sim", "ground", "messages", "bridge"]
TOP = sorted(
    p.name for p in ROOT.iterdir() if not p.name.startswith(".") or p.name == ".ci"
)  # top-level entries a backticked path may start with
GENERATED = ("recordings", "config/keys", "keys", "campaign_results", "campaign_store", "results")

LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def doc_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += [ROOT / pkg / "README.md" for pkg in PACKAGES if (ROOT / pkg / "README.md").exists()]
    return [f for f in files if f.exists()]


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())  # punctuation goes, _ stays
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text())
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*$", text, re.M)}


def repo_path(token: str) -> str | None:
    """The repository path a code span names, or None when it names none."""
    token = token.strip()
    if any(c in token for c in "<>*{}$ =,|") or "://" in token:
        return None
    token = re.sub(r":\d+(-\d+)?$", "", token)  # file:line or file:line-line
    token = token.removeprefix("./")
    head = token.split("/", 1)[0]
    if "/" not in token or head not in TOP:
        return None
    if any(token == g or token.startswith(g + "/") for g in GENERATED):
        return None
    return token


def problems_in(doc: Path) -> list[str]:
    text = doc.read_text()
    rel = doc.relative_to(ROOT)
    out = []
    for m in LINK.finditer(text):
        target = m.group(1) or m.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("//"):
            continue  # http:, https:, mailto: ...
        path, _, fragment = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            out.append(f"{rel}: link to {target}: no such file")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            out.append(f"{rel}: link to {target}: no heading #{fragment} in {path or rel}")
    package = doc.parent.name if doc.parent.parent == ROOT and doc.parent.name in PACKAGES else None
    for m in CODE_SPAN.finditer(text):
        token = m.group(1).strip()
        path = repo_path(token)
        if path is not None and not (ROOT / path).exists():
            out.append(f"{rel}: `{token}`: no such path in the repository")
        elif (
            package
            and path is None
            and re.fullmatch(r"[\w/]+\.py", token)
            and not (ROOT / package / token).exists()
        ):
            out.append(f"{rel}: `{token}`: no such module in {package}/")
    return out


def test_every_link_and_path_in_the_docs_exists():
    problems = [p for doc in doc_files() for p in problems_in(doc)]
    assert not problems, "\n".join(problems)


def test_the_docs_are_checked():
    names = {str(f.relative_to(ROOT)) for f in doc_files()}
    assert {"README.md", "docs/architecture.md", "flight/README.md"} <= names


def test_nothing_names_the_design_file_outside_the_repository():
    name = "DESIGN" + ".md"  # spelled so that this file does not name it
    out = subprocess.run(
        ["git", "grep", "-n", "-I", name], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if out.returncode not in (0, 1):  # no git here: read the tracked kinds of file directly
        hits = [
            str(p.relative_to(ROOT))
            for ext in ("*.md", "*.py", "*.toml", "*.sh", "*.yml")
            for p in ROOT.rglob(ext)
            if ".venv" not in p.parts and name in p.read_text(errors="replace")
        ]
    else:
        hits = out.stdout.splitlines()
    assert not hits, f"{name} is not in this repository; point at docs/ instead:\n" + "\n".join(
        hits
    )
