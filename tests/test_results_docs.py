"""docs/results/README.md against the CSV tables committed beside it: every generated block
is what ``python -m mjx_reach.analysis.docs_tables docs/results`` gives, and the numbers
issue 22 corrected stay corrected."""

import re
from pathlib import Path

import pandas as pd
import pytest

from mjx_reach.analysis import docs_tables

DOCS = Path(__file__).resolve().parents[1] / "docs" / "results"
TEXT = (DOCS / "README.md").read_text()


def test_every_generated_block_matches_its_csvs():
    stale = docs_tables.stale_blocks(DOCS, TEXT)
    assert not stale, f"run: python -m mjx_reach.analysis.docs_tables docs/results ({stale})"


def test_every_table_is_in_the_readme_once():
    own = set(docs_tables.TABLES) | set(docs_tables.PROSE)
    names = [m["name"] for m in docs_tables.BLOCK.finditer(TEXT) if m["name"] in own]
    elsewhere = {"world-search-readme", "bench-readme", "bench-targets"}  # README, docs/bench
    assert sorted(names) == sorted((set(docs_tables.TABLES) | set(docs_tables.PROSE)) - elsewhere)


def test_the_repository_readme_blocks_match_the_data():
    """The results section of the repository's README: its generated sentences are what
    the committed per-seed CSVs give."""
    top = DOCS.parents[1] / "README.md"
    bench = DOCS.parent / "bench" / "README.md"
    article = DOCS.parent / "article.md"
    assert docs_tables.documents(DOCS) == [DOCS / "README.md", bench, article, top]
    text = top.read_text()
    for name in ("article-abstract", "article-verdicts", "world-search-readme", "bench-readme"):
        assert f"<!-- generated: {name} -->" in text
    assert not docs_tables.stale_blocks(DOCS, text)


def test_the_bench_readme_states_the_committed_run():
    """docs/bench/README.md's table of issue 27's targets is what docs/bench/bench.json
    gives, and a target reads "met" only where the figure meets it."""
    text = (DOCS.parent / "bench" / "README.md").read_text()
    assert [m["name"] for m in docs_tables.BLOCK.finditer(text)] == ["bench-targets"]
    assert not docs_tables.stale_blocks(DOCS, text)
    table = docs_tables.bench_targets(DOCS)
    compile_row = table[table["target (issue 27)"].str.startswith("cold compile")].iloc[0]
    seconds = float(compile_row.iloc[1].split()[0])
    assert compile_row.iloc[3] == ("met" if seconds <= 8.0 else "not met")


def test_a_block_that_disagrees_is_found_and_rewritten():
    """Change one figure of a generated block: the check names the block, and a rewrite
    restores the CSVs' value."""
    block = TEXT.split("<!-- generated: capacity -->", 1)[1].split("<!-- end -->", 1)[0]
    row = next(line for line in block.splitlines() if re.search(r"\| \d+\.\d \[", line))
    number = re.search(r"(\d+\.\d) \[", row).group(1)
    altered = row.replace(f"{number} [", f"{float(number) + 0.1:.1f} [", 1)
    wrong = TEXT.replace(row, altered, 1)
    assert wrong != TEXT
    assert docs_tables.stale_blocks(DOCS, wrong) == ["capacity"]
    assert docs_tables.rewrite(DOCS, wrong) == TEXT
    assert docs_tables.main([str(DOCS), "--check"]) == 0


def test_unknown_block_is_an_error():
    with pytest.raises(KeyError, match="nope"):
        docs_tables.rewrite(DOCS, "<!-- generated: nope -->\n<!-- end -->")


def test_corrected_numbers():
    """The numbers issue 22 corrected stay out of the prose (which now has none outside the
    generated blocks, tests/test_article.py): the 1-expert model's second handle in
    sequential training is 0.3 % on average in one order, not 0 % in every seed."""
    flat = re.sub(r"\s+", " ", TEXT)
    assert "p = 0.28" not in flat and "0 % in every seed" not in flat
    matrix = pd.read_csv(DOCS / "sequential" / "phase_matrix.csv")
    second = matrix[(matrix["model"] == "1E rank") & matrix["after phase"].str.startswith("2 ")]
    assert sorted(second[["left", "right"]].min(axis=1)) == [0.0, 0.3]


def test_ability_schedule_is_the_models():
    """The timeline table's A uses the model's default schedule."""
    from mjx_reach.sweep.spec import default_settings

    defaults = default_settings()
    assert (defaults["ability_start"], defaults["ability_end"]) == (
        docs_tables.ABILITY_START,
        docs_tables.ABILITY_END,
    )


def test_readme_results_section_names_no_untabled_figure():
    """The figures issue 22 found without a table behind them are gone from the top-level
    README's 'Results so far' too."""
    readme = (DOCS.parents[1] / "README.md").read_text()
    section = readme[readme.index("## Results so far") :]
    flat = re.sub(r"\s+", " ", section)
    for phrase in ("12 of 15 reach 85 %", "0 % in every seed", "p = 0.28"):
        assert phrase not in flat, phrase
