"""The docs as a newcomer follows them: every relative link in the README and docs/ leads to a
file (and heading) that exists, and the layout in docs/reference.md names the package's
modules as the tree holds them."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {_slug(line.lstrip("#")) for line in page.read_text().splitlines()
            if line.startswith("#")}


def test_every_relative_link_resolves():
    broken = []
    for page in PAGES:
        for target in LINK.findall(page.read_text()):
            if re.match(r"[a-z]+:", target):              # http:, https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            if not file.exists():
                broken.append(f"{page.name}: {target} (no such file)")
            elif anchor and file.suffix == ".md" and anchor not in _anchors(file):
                broken.append(f"{page.name}: {target} (no such heading)")
    assert not broken, broken
    assert len(PAGES) >= 5 and (ROOT / "README.md").read_text().count("\n") <= 250


def test_the_layout_names_the_modules_of_the_tree():
    text = (ROOT / "docs" / "reference.md").read_text()
    layout = text[text.index("## Layout"):]
    named = set(re.findall(r"\b(\w+)\.py\b", layout)) - {"setup", "__init__", "test_layers"}
    modules = {p.stem for p in (ROOT / "robot_phm").rglob("*.py") if p.stem != "__init__"}
    assert not named - modules, f"named in the layout, not in the tree: {named - modules}"
    assert not modules - named, f"in the tree, not in the layout: {sorted(modules - named)}"
