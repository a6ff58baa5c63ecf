"""Every relative link of the documentation points to a file that exists, and every `#anchor` of such a
link (or of a link within the page) to a heading of that file, as GitHub names headings."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted(
    ["README.md", "CONTRIBUTING.md", "benchmarks/README.md", "experiments/README.md"]
    + [str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")]
)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def links(text: str) -> list[str]:
    """The targets of the markdown links of `text`, code blocks and inline code left out."""
    text = re.sub(r"`[^`\n]*`", "", FENCE.sub("", text))
    return LINK.findall(text)


def anchors(text: str) -> set[str]:
    """The ids GitHub gives the headings of `text`: lower case, punctuation but - and _ dropped, spaces to -,
    a repeated id numbered -1, -2, ..."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", text).splitlines():
        m = re.match(r"#{1,6} (.*)", line)
        if not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_the_helpers_on_hand_made_markdown():
    text = (
        "# Table II: Vicsek (M = 50, 80)\n## Env step (env_scaling.py)\n## Env step (env_scaling.py)\n"
        "```\n# not a heading [x](nowhere.md)\n```\n"
        "see [a](docs/a.md#x), ![fig](r/f.png), `[code](no.md)` and [web](https://example.org)\n"
    )
    assert anchors(text) == {"table-ii-vicsek-m--50-80", "env-step-env_scalingpy", "env-step-env_scalingpy-1"}
    assert links(text) == ["docs/a.md#x", "r/f.png", "https://example.org"]


@pytest.mark.parametrize("doc", DOCS)
def test_every_relative_link_points_to_an_existing_file_and_heading(doc):
    text = (ROOT / doc).read_text(encoding="utf-8")
    bad = []
    for target in links(text):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (ROOT / doc).parent / path if path else ROOT / doc
        if not file.exists():
            bad.append(f"{target}: no file {file.relative_to(ROOT) if file.is_relative_to(ROOT) else file}")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file.read_text(encoding="utf-8")):
            bad.append(f"{target}: no heading #{anchor} in {file.resolve().relative_to(ROOT)}")
    assert not bad, f"{doc}: " + "; ".join(bad)


def test_the_documentation_has_the_pages_the_readme_promises():
    assert {"README.md", "CONTRIBUTING.md", "docs/method.md", "docs/results.md", "docs/tracks.md"} <= set(DOCS)
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 300
