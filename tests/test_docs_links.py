"""Every relative link of the README and of docs/*.md resolves in a clone (a file or folder
of the repository; anchors within a page are not checked against its headings)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code blocks hold no links
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    missing = [t for t in _links(page) if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to files that are not there: {missing}"


def test_the_readme_is_a_guide_and_links_every_reference_page():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    for name in ("numerics", "dashboard", "api", "security", "deployment", "studies"):
        assert f"](docs/{name}.md)" in readme


def test_the_studies_page_names_every_kpi_of_results_csv():
    # issue 22 item 17: the list left out max_abs_tau_u and max_abs_tau_r
    from studies.kpis import KPI_COLUMNS

    text = (ROOT / "docs" / "studies.md").read_text()
    section = text.split("### KPIs and results.csv", 1)[1].split("\n#", 1)[0]
    missing = set(KPI_COLUMNS) - set(re.findall(r"`([a-z_0-9]+)`", section))
    assert not missing, f"docs/studies.md leaves out {sorted(missing)}"


def test_the_compile_time_is_given_once_in_the_same_words():
    # issue 22 item 17: "a minute or more" in one page, "half a minute" in another
    pages = {p.name: p.read_text() for p in PAGES}
    assert not [n for n, t in pages.items() if "a minute or more" in t]
    assert "about half a minute" in pages["numerics.md"] and "about half a minute" in pages["api.md"]
