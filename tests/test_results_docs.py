"""docs/results/README.md against the CSV tables committed beside it: every generated block
is what ``python -m mjx_reach.analysis.docs_tables docs/results`` gives, and the numbers
issue 22 corrected stay corrected."""

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from mjx_reach.analysis import docs_tables

DOCS = Path(__file__).resolve().parents[1] / "docs" / "results"
TEXT = (DOCS / "README.md").read_text()


def test_every_table_is_in_the_readme_once():
    own = set(docs_tables.TABLES) | set(docs_tables.PROSE)
    names = [m["name"] for m in docs_tables.BLOCK.finditer(TEXT) if m["name"] in own]
    elsewhere = {  # in README and docs/bench/README.md
        "world-search-readme",
        "bench-readme",
        "suite-readme",
        "bench-targets",
        "bench-targets-2026-12-18",
        "bench-chunks",
        "bench-chunks-prose",
        "bench-chunks-gain",
        "suite-target",
        "suite-files",
    }
    assert sorted(names) == sorted((set(docs_tables.TABLES) | set(docs_tables.PROSE)) - elsewhere)


def test_the_repository_readme_blocks_match_the_data():
    """The results section of the repository's README: its generated sentences are what
    the committed per-seed CSVs give."""
    top = DOCS.parents[1] / "README.md"
    bench = DOCS.parent / "bench" / "README.md"
    article, model = DOCS.parent / "article.md", DOCS.parent / "model.md"
    assert docs_tables.documents(DOCS) == [DOCS / "README.md", bench, article, model, top]
    text = top.read_text()
    for name in ("article-abstract", "article-verdicts", "world-search-readme", "bench-readme"):
        assert f"<!-- generated: {name} -->" in text
    assert not docs_tables.stale_blocks(DOCS, text)


def test_the_bench_readme_states_the_committed_run():
    """docs/bench/README.md's table of issue 27's targets is what docs/bench/bench.json
    gives, and a target reads "met" only where the figure meets it."""
    text = (DOCS.parent / "bench" / "README.md").read_text()
    names = [m["name"] for m in docs_tables.BLOCK.finditer(text)]
    assert names == [
        "suite-target",
        "suite-files",
        "bench-targets",
        "bench-chunks-prose",
        "bench-chunks",
        "bench-chunks-gain",
        "bench-targets-2026-12-18",
    ]
    assert not docs_tables.stale_blocks(DOCS, text)
    for run in ("bench.json", "bench_2026-12-18T0007.json"):  # the latest and the kept run
        table = docs_tables.bench_targets(DOCS, run)
        compile_row = table[table["target (issue 27)"].str.startswith("cold compile")].iloc[0]
        seconds = float(compile_row.iloc[1].split()[0])
        assert compile_row.iloc[3] == ("met" if seconds <= 8.0 else "not met")
        parts = table[table["target (issue 27)"].str.startswith("the whole step")].iloc[0]
        ratio = float(parts.iloc[1].split("x")[0])
        assert parts.iloc[3] == ("met" if ratio <= 1.2 else "not met")
    # the sweep's before and after, beside the latest run only: a measurement, not a target
    latest = docs_tables.bench_targets(DOCS)
    sweep = latest[latest["target (issue 27)"].str.contains("end to end")]
    assert list(sweep.iloc[:, 3]) == ["measured"]
    chunks = docs_tables.bench_chunks(DOCS)
    assert chunks.iloc[0, 0] == "all" and chunks.iloc[0, 3] == "1.00x"
    assert any("(the runner's)" in v for v in chunks.iloc[:, 0])
    # "the runner's chunks are the fastest row" only where its best is the table's largest
    gain = docs_tables.bench_chunks_gain(DOCS)
    best = chunks.set_index(chunks.columns[0])["best"].str.replace(",", "").astype(float)
    runner_is_fastest = best.idxmax().endswith("(the runner's)")
    assert ("the runner's chunks are the fastest row" in gain) == runner_is_fastest


def test_a_block_that_disagrees_is_found_and_rewritten():
    """Change one figure of a generated block: the check names the block, and a rewrite
    restores the CSVs' value."""
    # the README's capacity block and the prose around it (the whole README's blocks are
    # checked below, once: each rendering reads the CSVs again)
    start = TEXT.index("<!-- generated: capacity -->")
    end = TEXT.index("<!-- end -->", start) + len("<!-- end -->")
    text = "Some prose.\n\n" + TEXT[start:end] + "\n\nMore prose.\n"
    row = next(line for line in text.splitlines() if re.search(r"\| \d+\.\d \[", line))
    number = re.search(r"(\d+\.\d) \[", row).group(1)
    altered = row.replace(f"{number} [", f"{float(number) + 0.1:.1f} [", 1)
    wrong = text.replace(row, altered, 1)
    assert wrong != text
    assert docs_tables.stale_blocks(DOCS, text) == []
    assert docs_tables.stale_blocks(DOCS, wrong) == ["capacity"]
    assert docs_tables.rewrite(DOCS, wrong) == text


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


def test_every_document_s_blocks_match_the_data(capsys):
    """Every file the docs tables write (docs/results/README.md, the model's searched
    defaults among them), by the command's own check, which names each stale block."""
    code = docs_tables.main([str(DOCS), "--check"])
    stale = capsys.readouterr().err
    assert code == 0, f"{stale}: run python -m mjx_reach.analysis.docs_tables docs/results"
    assert DOCS / "README.md" in docs_tables.documents(DOCS)
    assert DOCS.parent / "model.md" in docs_tables.documents(DOCS)


def _readings_docs(root: Path, search: dict[str, str], options: dict[str, str]) -> Path:
    for study, held in (("readings_search", search), ("readings_options", options)):
        (root / study / "data" / study).mkdir(parents=True)
        rows = [{"variant": v, "gating": "rank", "claims held": h} for v, h in held.items()]
        rows.append({"variant": "literal", "gating": "softmax", "claims held": "16/16"})
        pd.DataFrame(rows).to_csv(root / study / "readings.csv", index=False)
    cells = pd.DataFrame({"seed": [1000, 1001, 1002]})
    rows = root / "readings_search" / "data" / "readings_search"
    cells.to_parquet(rows / "cells.parquet")
    code = {"commit": "9797579bad52", "dirty": False, "source_digest": "x"}
    (rows / "manifest.json").write_text(json.dumps({"environment": {"code": code}}))
    return root


def test_the_readings_choice_says_where_the_defaults_stand(tmp_path):
    """The search's criterion on the committed tables, in words: the rank rows only (a
    softmax row that holds more is not the paper's model), ties named together, the
    default's standing, and the sentence on the first run's order only where the order
    changed; the paired critic, not the paper, apart from the paper's options."""
    docs = _readings_docs(
        tmp_path / "moved",
        {"literal": "7/16", "literal-75": "10/16", "calibrated": "8/16", "unit": "10/16"},
        {"default": "2/10", "init-0.1": "4/10", "mix-0.5": "10/10"},
    )
    text = docs_tables.readings_choice(docs)
    assert "held most by *literal-75* and *unit* (10 of 16)" in text
    assert "the default, *calibrated*, holds 8, and 2 of the 4 hold more" in text
    assert "3 seeds 1000-1002" in text and "is not robust" in text
    assert "held most by *init-0.1* (4 of 10); the default, *default*, holds 2, and 1" in text
    assert "the paired critic, not the paper, holds *mix-0.5* 10/10" in text
    assert "16/16" not in text
    kept = _readings_docs(
        tmp_path / "kept",
        {"literal": "7/16", "calibrated": "12/16", "calibrated-15": "12/16"},
        {"default": "6/10", "De-x20": "1/10"},
    )
    text = docs_tables.readings_choice(kept)
    assert (
        "*calibrated* and *calibrated-15* (12 of 16); the default, *calibrated*, is one of them"
        in text
    )
    assert "as its first run did" in text and "not robust" not in text
    assert "the default, *default*, is it" in text and "paired critic" not in text
