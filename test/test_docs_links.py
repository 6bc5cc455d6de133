"""The README's and docs/'s links lead somewhere: every relative file exists and every
``#anchor`` is a heading of the page it points into (GitHub's heading anchors)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^()\s]*)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def anchor_of(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    seen: dict[str, int] = {}
    found = set()
    for heading in re.findall(r"^#{1,6} (.+)$", text, re.M):
        slug = anchor_of(heading)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        found.add(slug if n == 0 else f"{slug}-{n}")
    return found


def test_anchor_of_follows_github() -> None:
    assert anchor_of("Real crowds (ETH / Hotel)") == "real-crowds-eth--hotel"
    assert (
        anchor_of(
            "Real crowds: asking more room of later passes (`ssa.escape.clearance_growth_mps`)"
        )
        == "real-crowds-asking-more-room-of-later-passes-ssaescapeclearance_growth_mps"
    )


def broken_links(page: Path) -> list[str]:
    """The links of ``page`` that lead nowhere, each with why."""
    broken = []
    for target in LINK.findall(FENCE.sub("", page.read_text())):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        into = (page.parent / path).resolve() if path else page
        if not into.exists():
            broken.append(f"{target}: no file {into}")
        elif anchor and (into.suffix != ".md" or anchor not in anchors(into)):
            broken.append(f"{target}: no heading #{anchor} in {into.name}")
    return broken


def test_broken_links_are_found(tmp_path: Path) -> None:
    (tmp_path / "other.md").write_text("# Other page\n\n## A section\n")
    page = tmp_path / "page.md"
    page.write_text(
        "# Title\n\n## Set up (quickly)\n\n```sh\n# not a heading\n```\n"
        "[ok](#set-up-quickly) [ok](other.md#a-section) [ok](https://example.org/#x)\n"
        "[bad](#not-a-heading) [bad](other.md#title) [bad](missing.md)\n"
    )
    assert [b.split(":")[0] for b in broken_links(page)] == [
        "#not-a-heading",
        "other.md#title",
        "missing.md",
    ]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page: Path) -> None:
    broken = broken_links(page)
    assert not broken, "\n".join(broken)
