"""What the article cites: one version in pyproject.toml, the package, CITATION.cff and
CHANGELOG.md, and a citation file that names the paper it replicates."""

from __future__ import annotations

import tomllib
from pathlib import Path

import yaml

import mjx_reach

ROOT = Path(__file__).resolve().parents[1]


def test_one_version_everywhere():
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert mjx_reach.__version__ == version
    assert citation["version"] == version
    assert f"## [{version}]" in (ROOT / "CHANGELOG.md").read_text()


def test_the_citation_names_the_replicated_paper():
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert citation["cff-version"] == "1.2.0" and citation["type"] == "software"
    (paper,) = [r for r in citation["references"] if r["type"] == "conference-paper"]
    assert [a["family-names"] for a in paper["authors"]] == [
        "Caligiore",
        "Mirolli",
        "Parisi",
        "Baldassarre",
    ]
    assert paper["year"] == 2010 and "EpiRob 2010" in paper["conference"]["name"]
