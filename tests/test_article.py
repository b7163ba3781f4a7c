"""Issue 30: the article (docs/article.md) and README's results section. Every number is
in a generated block that matches the committed data; none is typed outside one; the
verdict rule, the representative seed and the words for counts, worked by hand."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from mjx_reach.analysis import article, docs_tables

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "results"
ARTICLE = ROOT / "docs" / "article.md"

ALLOWED = re.compile(
    r"Figs?\. \d(-\d)?|Table \d|eqs?\. \d+|section \d+[a-z]?|issue \d+|\(2010\)|2-DOF"
    r"|ReScience C|`[^`]*`|\]\([^)]*\)|^#+ \d+\.|float(32|64)"
    r"|\[95% (percentile bootstrap CI|Wilson interval)\]",
    re.M,
)
"""What may carry a digit outside a generated block: the paper's figure, table and
equation numbers, a section or issue number (a heading's too), the paper's year, code
and file names, the float widths and the stated level of the intervals."""


def prose_outside_blocks(text: str) -> str:
    return ALLOWED.sub("", docs_tables.BLOCK.sub("", text))


def readme_results() -> str:
    readme = (ROOT / "README.md").read_text()
    return readme[readme.index("## Results so far") : readme.index("## The package")]


@pytest.mark.parametrize("name", ["article", "readme", "results-readme"])
def test_no_number_is_typed_outside_a_generated_block(name):
    text = {
        "article": ARTICLE.read_text,
        "readme": readme_results,
        "results-readme": (DOCS / "README.md").read_text,
    }[name]()
    digits = re.findall(r"[^\n]*\d[^\n]*", prose_outside_blocks(text))
    assert not digits, digits[:3]


def test_the_article_is_what_the_data_give():
    text = ARTICLE.read_text()
    assert not docs_tables.stale_blocks(DOCS, text), "run python -m mjx_reach.analysis.docs_tables"
    names = {m["name"] for m in docs_tables.BLOCK.finditer(text)}
    assert set(article.PROSE) | set(article.TABLES) <= names
    for heading in ("## Abstract", "## The model and the world", "## Reproducing it"):
        assert heading in text


def test_the_typed_number_check_can_fail():
    assert prose_outside_blocks("held in most seeds (12 of 16)").strip()
    assert not re.search(r"\d", prose_outside_blocks("eq. 10 and Fig. 6 in `sweeps/x2.toml`"))


STUDY_RESULT = re.compile(
    r"\b\d+ of (the )?\d+( fresh)? seeds|\b\d+/\d+ seeds"
    r"|\d(\.\d+)? ?%? \[\d+(\.\d+)?, \d+(\.\d+)?\]|\bp = 0?\.\d"
)
"""A study's result as the reports write one (k of n seeds, an IQM with its interval, a
p-value). The design documents keep their dated probes of the world's construction, but a
result of a committed study they cite from the generated tables: typed, it drifts (in
docs/world.md "12 of the 25 seeds" and "65.0 % [59.3, 70.2]" had once)."""


@pytest.mark.parametrize(
    "path", ["docs/world.md", "docs/model.md", "docs/architecture.md", "docs/bench/README.md"]
)
def test_the_design_documents_type_no_study_result(path):
    text = docs_tables.BLOCK.sub("", (ROOT / path).read_text())
    assert not [m.group(0) for m in STUDY_RESULT.finditer(text)]


def test_the_study_result_check_can_fail():
    typed = "separate two handles in 15 of 32 seeds; 12 of the 25 seeds; 65.0 % [59.3, 70.2]"
    assert len(STUDY_RESULT.findall(typed)) == 3
    assert not STUDY_RESULT.search("b = 6 gives 0.834; the cup at (0.0, 0.3) m; [0, 1]")


@pytest.mark.parametrize(
    "verdicts, expected",
    [
        (["holds", "holds", "n/a"], article.RE),
        (["holds", "does NOT hold"], article.PARTLY),
        (["does NOT hold", "n/a"], article.NOT_RE),
        (["n/a"], article.NOT_JUDGED),
        ([], article.NOT_JUDGED),
    ],
)
def test_the_verdict_rule(verdicts, expected):
    assert article.verdict(verdicts) == expected


def test_a_claim_belongs_to_the_figure_it_cites_else_to_table_1():
    assert article.result_of("faster early (Fig. 3)") == "Fig. 3"
    assert article.result_of("yes (Fig. 6, one seed)") == "Fig. 6"
    assert article.result_of("90.62% left, 98.44% right") == "Table 1 and Fig. 4"


def test_counts_in_words_say_all_and_none_only_at_n_of_n_and_zero():
    assert article._count_words(16, 16, "seeds") == "all 16 seeds"
    assert article._count_words(0, 16, "seeds") == "none of the 16 seeds"
    assert article._count_words(15, 16, "seeds") == "15 of the 16 seeds"
    assert article._ranges([3, 0, 1, 2, 7, 9, 10]) == "0-3, 7, 9-10"


def test_the_representative_seed_is_nearest_the_median():
    """Three 4E seeds (a 1E cell beside them is ignored): medians left 0.8, right 0.6;
    distances 0.1 + 0.0, 0.0 + 0.4, 0.6 + 0.5: seed 0."""
    cells = pd.DataFrame(
        {
            "cell_id": ["a", "b", "c", "d"],
            "seed": [0, 1, 2, 0],
            "experiment": ["two", "two", "two", "two"],
            "n_experts": [4, 4, 4, 1],
            "gating": ["rank"] * 4,
        }
    )
    rows = []
    for cell, left, right in (("a", 0.9, 0.6), ("b", 0.8, 1.0), ("c", 0.2, 0.1), ("d", 0.8, 0.6)):
        for condition, success in (("left", left), ("right", right)):
            rows.append(
                {"cell_id": cell, "condition": condition, "success": success, "in_experiment": True}
            )
    ev = pd.DataFrame(rows)
    assert article.representative_seed(ev, cells) == 0
    assert article.representative_seed(ev[ev["cell_id"] == "d"], cells) is None


def _tiny_docs(tmp_path: Path, claims: pd.DataFrame) -> Path:
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "sweeps" / "studies.toml").write_text(
        '[[study]]\nname = "paper"\nsweep = "sweeps/p.toml"\nresults = "results/p"\n'
        'report = "docs/results/p"\ncheck_seeds = [0]\n'
    )
    (tmp_path / "docs" / "results" / "p").mkdir(parents=True)
    claims.to_csv(tmp_path / "docs" / "results" / "p" / "claims.csv", index=False)
    return tmp_path / "docs" / "results"


def test_the_abstract_counts_what_the_claims_say(tmp_path):
    claims = pd.DataFrame(
        {
            "claim": [
                "one handle: the 1-expert model learns faster early",
                article.SEPARATION_CLAIM,
                "two handles, 4 experts: left >= 85%",
                "the paper's Table 1 pattern in a single seed",
            ],
            "paper": ["faster early (Fig. 3)", "different (Fig. 6)", "90.62%", "one seed"],
            "ours": ["-", "15/32 seeds", "86%", "4/32 seeds"],
            "verdict": ["holds", "does NOT hold", "holds", "n/a"],
            "k": [-1, 15, 21, 4],
            "n": [32, 32, 32, 32],
        }
    )
    docs = _tiny_docs(tmp_path, claims)
    table = article.verdict_table(docs).set_index("the paper's result")
    assert table.loc["Fig. 3", "verdict"] == article.RE
    assert table.loc["Fig. 6", "verdict"] == article.NOT_RE
    assert table.loc["Table 1 and Fig. 4", "verdict"] == article.RE
    assert table.loc["Table 1 and Fig. 4", "shown, not counted"] == 1
    text = article.abstract(docs)
    assert text.startswith("Of the paper's 4 results we judge 3: [Re] Table 1 and Fig. 4, Fig. 3")
    assert "[¬Re] Fig. 6." in text
    assert "Across 32 seeds, 2 of the 3 claims that could fail hold." in text
    assert "end apart in 15/32 (47 %, [31, 64]) seeds." in text
    assert (
        "in a single seed of ours (Wilson intervals) the whole of its Table 1 appears in 4/32"
        in text
    )
    assert "lenient" not in text  # that claim is not in this table
    assert "No committed per-seed rows" in article.representative(docs)
    assert "not yet been regenerated" in article.reproduction(docs)


def test_the_reproduction_table_gives_the_wall_time_of_the_sitting_that_ran_the_sweep(tmp_path):
    """A study whose sweep ran in an earlier sitting (its rows reused now) shows that
    sitting's wall time and expected time, not the seconds it took to rewrite its report."""
    record = {
        "commit": "f" * 40,
        "dirty": False,
        "status": "complete",
        "command": "python -m mjx_reach.reproduce run --reuse-rows 9797579",
        "earlier_invocations": [{"commit": "9" * 40}, {"commit": "9" * 40}],
        "studies": {
            "a": {
                "state": "from committed rows",
                "wall_seconds": 2.0,
                "results_code": "979757900000 (clean)",
                "earlier": {
                    "state": "ran",
                    "wall_seconds": 600.0,
                    "expected_seconds": 300.0,
                    "replicate_steps_run": 1_200_000,
                },
            },
            "b": {"state": "ran", "wall_seconds": 90.0, "results_code": "979757900000 (clean)"},
        },
    }
    (tmp_path / "REPRODUCTION.json").write_text(json.dumps(record))
    text = article.reproduction(tmp_path)
    assert "3 invocations in the record" in text
    assert "| a | from committed rows | ran | 10.0 | 5.0 | 2,000 | 979757900000 (clean) |" in text
    assert "| b | ran | ran | 1.5 | - | - | 979757900000 (clean) |" in text
    assert "No whole reproduce-check has been timed yet" in text
    times = {
        "commit": "a" * 40,
        "date": "2026-12-20T02:00:00Z",
        "machine": {"cpu_count": 2, "processor": "x86_64"},
        "jobs": 2,
        "wall_seconds": 780.0,
        "studies": {"a": {}, "b": {}},
    }
    (tmp_path / "CHECK_TIMES.json").write_text(json.dumps(times))
    timed = article.reproduction(tmp_path)
    assert "The reproduce-check last took 13.0 min in 2 workers, 2 studies, at commit" in timed
    assert "`aaaaaaaaaaaa` on 2026-12-20T02:00:00Z (2 CPUs, x86_64)" in timed
    assert "compilation cache" not in timed  # a record that does not say
    times["compilation_cache"] = "empty"
    (tmp_path / "CHECK_TIMES.json").write_text(json.dumps(times))
    cold = article.reproduction(tmp_path)
    assert "2 studies, from an empty compilation cache (every program compiled), at" in cold


def test_the_discussion_lists_every_claim_that_does_not_hold_and_only_those():
    text = article.discussion(DOCS)
    failing, shown = text.split("What the paper shows in its one seed")[:2]
    frame = article.claims(DOCS)
    for _, row in frame.iterrows():
        line = f"- {row['claim']} ("
        if row["verdict"] == "does NOT hold":
            assert line in failing and line not in shown
        elif row["verdict"] == "holds":
            assert line not in text
        else:
            assert line in shown and line not in failing
    n_failed = int((frame["verdict"] == "does NOT hold").sum())
    n_counted = int(frame["verdict"].isin(article.COUNTED).sum())
    words = article._count_words(n_failed, n_counted, "claims that could fail")
    assert f"{words} do not hold" in failing
