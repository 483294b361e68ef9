"""The README is a user's page: short, no engineering log, and every link in it leads somewhere."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_README_LINES = 250
LINK = re.compile(r"\]\(([^)#\s]+)(?:#([^)\s]+))?\)")


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(markdown: Path) -> set[str]:
    return {github_anchor(m.group(1)) for m in re.finditer(r"^#+ (.+)$", markdown.read_text(), re.M)}


def test_the_readme_is_short_and_not_a_log():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_README_LINES
    assert not re.search(r"\bissue \d+|this round|the round (before|after)", text, re.I)


def test_every_link_of_the_readme_resolves():
    links = LINK.findall(README.read_text())
    assert links, "no links found: the pattern is wrong"
    for target, anchor in links:
        if target.startswith(("http://", "https://")):
            continue
        path = ROOT / target
        assert path.exists(), target
        if anchor:
            assert anchor in anchors(path), f"{target}#{anchor}"


def test_the_anchor_rule_matches_githubs():
    assert github_anchor("Service latency and throughput") == "service-latency-and-throughput"
    assert github_anchor("Avoidance variants: CHOMP buffer") == "avoidance-variants-chomp-buffer"
