"""The documentation's relative links lead somewhere: a renamed or removed page breaks a test, not a reader."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# [text](target) and ![alt](target), the target up to a space, a closing parenthesis or an anchor
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s#]+)(?:#[^)\s]*)?\)")


def relative_links(page: Path) -> list[str]:
    """The page's link targets that name a file of this repository (not a web address or an anchor alone)."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code blocks hold commands, not links
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_names_a_file_or_folder_that_exists(page):
    missing = [t for t in relative_links(page) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to {missing}, which do not exist"


def test_the_link_pattern_reads_links_images_and_anchors_and_skips_web_addresses(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("[a](docs/x.md) ![fig](f.png) [b](y.md#part) [web](https://example.org/z.md) [c](#here)\n"
                    "```bash\n[not](a-link.md)\n```\n")
    assert relative_links(page) == ["docs/x.md", "f.png", "y.md"]
