"""The article (``docs/article.md``, ReScience C's shape, issue 30): its generated blocks.

The article is prose around blocks ``<!-- generated: NAME -->`` ... ``<!-- end -->`` that
:mod:`mjx_reach.analysis.docs_tables` rewrites, as it does the README's: the blocks named
here (:data:`PROSE`, :data:`TABLES`) and any of docs_tables' own tables. Every number of
the article is inside a block, computed from the committed CSVs and per-seed data under
``docs/results/`` (``tests/test_article.py`` fails on a digit in the prose outside them,
beyond figure, table, equation, section and issue numbers).

**The verdict rule**, stated once (:data:`VERDICT_RULE`): each of the paper's results is
judged by the claims of the paper's study (``paper/claims.csv``) that belong to it: a claim
whose ``paper`` column cites ``(Fig. N`` belongs to Fig. N, every other one to Table 1
(whose numbers Fig. 4 draws as bars, so the two are judged together). Only claims that
can fail count (verdict ``holds`` or ``does NOT hold``; the supplementary rows, ``n/a``,
are shown, not counted). [Re]: every counted claim holds; [¬Re]: none does; [~Re]: some
do. A result without a claim that can fail is not judged.

**The representative seed** (the paper shows one run; :func:`representative_seed`): among
the paper study's 4-expert two-handle seeds, the one whose final success on the two
handles is nearest the median over seeds (the sum of the absolute differences; ties: the
lowest seed), read from the committed per-seed rows.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pandas as pd

from mjx_reach.analysis.format import k_of_n
from mjx_reach.core.provenance import package_as_committed

PAPER_STUDY = "paper"
"""The paper's own study in ``sweeps/studies.toml`` (Table 1 at 32 seeds under the
package's default model); the article reads its report directory and per-seed rows."""
COUNTED = ("holds", "does NOT hold")
"""A claim's verdicts that count: it could fail."""
RE, PARTLY, NOT_RE, NOT_JUDGED = "[Re]", "[~Re]", "[¬Re]", "not judged"
VERDICT_RULE = (
    "A result of the paper is judged by the claims of our paper study that belong to it "
    "(a claim citing a figure belongs to that figure; every other one to Table 1, whose "
    "numbers Fig. 4 draws). Only claims that could fail count. **[Re]**: every one holds "
    "across seeds; **[¬Re]**: none does; **[~Re]**: some do; a result with no claim that "
    "could fail is *not judged*."
)
SEPARATION_CLAIM = "two handles, 4 experts: different actor experts for the two handles"
"""The claim the abstract quotes: eq. 10's separation of two handles' actor experts."""
TABLE1_IN_ONE_SEED = (
    ("the paper's Table 1 pattern in a single seed", "the whole of its Table 1 appears"),
    ("the same with the lenient 1-expert rule", "with the lenient one-expert rule"),
    ("two handles, 1 expert: one learned, the other not", "its one-expert half"),
    ("every 4-expert cell >= 85%", "its four-expert half"),
)
"""The claims (``claims.table1_in_one_seed``) the abstract gives the single-seed
probability of Table 1 with, in the paper's rule, the lenient one and each half."""
RESULTS = ("Table 1 and Fig. 4", "Fig. 3", "Fig. 5", "Fig. 6")
"""The paper's results in the article's order (Fig. 4 draws Table 1)."""


def result_of(paper_text: str) -> str:
    """The paper's result a claim belongs to, from its ``paper`` column."""
    for figure in ("Fig. 3", "Fig. 5", "Fig. 6"):
        if f"({figure}" in paper_text:
            return figure
    return RESULTS[0]


def verdict(claim_verdicts: list[str]) -> str:
    """:data:`VERDICT_RULE` over one result's claims."""
    counted = [v for v in claim_verdicts if v in COUNTED]
    if not counted:
        return NOT_JUDGED
    held = sum(v == "holds" for v in counted)
    return RE if held == len(counted) else NOT_RE if held == 0 else PARTLY


def _root(docs: Path) -> Path:
    """The repository's root, above its ``docs`` directory."""
    return Path(docs).resolve().parents[1]


def _studies_file(docs: Path) -> Path:
    return _root(docs) / "sweeps" / "studies.toml"


def _study(docs: Path, name: str) -> dict:
    """A study's entry of ``sweeps/studies.toml``."""
    (study,) = [
        s for s in tomllib.loads(_studies_file(docs).read_text())["study"] if s["name"] == name
    ]
    return study


def _rows_dir(study: dict) -> str | None:
    """Where a study's per-seed rows are committed, relative to the root: ``rows``, else
    ``REPORT/data/NAME`` (``mjx_reach.reproduce.Study.rows_dir``, above this layer)."""
    if study.get("rows"):
        return study["rows"]
    return f"{study['report']}/data/{study['name']}" if study.get("report") else None


def report_dir(docs: Path, name: str) -> Path:
    """The report directory of study ``name``, as ``sweeps/studies.toml`` names it."""
    return _root(docs) / _study(docs, name)["report"]


def paper_report(docs: Path) -> Path:
    """The report directory of :data:`PAPER_STUDY`."""
    return report_dir(docs, PAPER_STUDY)


def paper_rows(docs: Path) -> Path:
    """Where the paper study's per-seed rows are committed."""
    return _root(docs) / _rows_dir(_study(docs, PAPER_STUDY))


def claims(docs: Path) -> pd.DataFrame:
    """The paper study's claims, each with the result it belongs to."""
    frame = pd.read_csv(paper_report(docs) / "claims.csv", keep_default_na=False)
    return frame.assign(result=frame["paper"].map(result_of))


def verdict_table(docs: Path) -> pd.DataFrame:
    """Per result of the paper: its claims held of those that could fail, and the verdict."""
    frame = claims(docs)
    rows = []
    for result in RESULTS:
        mine = frame[frame["result"] == result]
        counted = mine[mine["verdict"].isin(COUNTED)]
        rows.append(
            {
                "the paper's result": result,
                "claims that could fail": len(counted),
                "of them hold": int((counted["verdict"] == "holds").sum()),
                "shown, not counted": int(len(mine) - len(counted)),
                "verdict": verdict(list(mine["verdict"])),
            }
        )
    return pd.DataFrame(rows)


def claims_by_result(docs: Path) -> pd.DataFrame:
    """Every claim of the paper study, grouped by the result it belongs to: the paper's
    value, ours across seeds, and its verdict."""
    frame = claims(docs)
    order = {r: i for i, r in enumerate(RESULTS)}
    frame = frame.assign(_order=frame["result"].map(order)).sort_values("_order", kind="stable")
    return frame[["result", "claim", "paper", "ours", "verdict"]].rename(
        columns={"result": "the paper's result", "paper": "the paper (one seed)", "ours": "ours"}
    )


def _count_words(k: int, n: int, what: str) -> str:
    """``k`` of ``n`` in words that say no more than the count: "all", "none" only at n/n
    and 0/n."""
    if n == 0:
        return f"no {what}"
    if k == n:
        return f"all {n} {what}"
    if k == 0:
        return f"none of the {n} {what}"
    return f"{k} of the {n} {what}"


def abstract(docs: Path) -> str:
    """The abstract's verdict sentences."""
    table = verdict_table(docs)
    judged = table[table["verdict"] != NOT_JUDGED]
    parts = []
    for label in (RE, PARTLY, NOT_RE):
        names = judged.loc[judged["verdict"] == label, "the paper's result"].tolist()
        if names:
            parts.append(f"{label} {', '.join(names)}")
    lines = [
        f"Of the paper's {len(table)} results we judge {len(judged)}: " + "; ".join(parts) + "."
    ]
    frame = claims(docs)
    counted = frame[frame["verdict"].isin(COUNTED)]
    held = int((counted["verdict"] == "holds").sum())
    n_seeds = int(pd.to_numeric(frame["n"], errors="coerce").max())
    lines.append(
        f"Across {n_seeds} seeds, {_count_words(held, len(counted), 'claims that could fail')} "
        "hold."
    )
    apart = frame[frame["claim"] == SEPARATION_CLAIM]
    for _, row in apart.iterrows():
        lines.append(
            "Under the paper's eq. 10 the two handles' actor experts end apart in "
            f"{k_of_n(int(row['k']), int(row['n']))} seeds."
        )
    found = frame.set_index("claim")
    parts = [
        f"{words} in {k_of_n(int(found.loc[claim, 'k']), int(found.loc[claim, 'n']))}"
        for claim, words in TABLE1_IN_ONE_SEED
        if claim in found.index
    ]
    if parts:
        lines.append(
            "The paper reports one seed; in a single seed of ours (Wilson intervals) "
            + "; ".join(parts)
            + "."
        )
    return " ".join(lines) + "\n"


PAIRED_CRITIC_STUDY = "critic_mix"
"""The paired-critic option's study (not the paper): the discussion sets its separation of
the two handles' actor experts beside eq. 10's."""


def _claim_line(row: pd.Series) -> str:
    return f"- {row['claim']} ({row['result']}): the paper {row['paper']}; ours {row['ours']}."


def discussion(docs: Path) -> str:
    """The discussion's lists, from the paper study's claims: what the paper's text says
    the model does that it does not across seeds (the counted claims that do not hold);
    what its one seed shows that we report as a fraction of seeds (the claims shown, not
    counted); and, beside eq. 10's separation of two handles, the paired-critic option's
    (not the paper), where its study is committed."""
    frame = claims(docs)
    failed = frame[frame["verdict"] == "does NOT hold"]
    shown = frame[~frame["verdict"].isin(COUNTED)]
    held = frame[frame["verdict"] == "holds"]
    lines = [
        "What the paper's text says the model does that, across seeds, it does not: "
        f"{_count_words(len(failed), len(failed) + len(held), 'claims that could fail')} "
        "do not hold.",
        "",
        *(_claim_line(row) for _, row in failed.iterrows()),
        "",
        "What the paper shows in its one seed, which we give as a fraction of seeds with no "
        "threshold (so no verdict):",
        "",
        *(_claim_line(row) for _, row in shown.iterrows()),
    ]
    apart = frame[frame["claim"] == SEPARATION_CLAIM]
    with_mix = report_dir(docs, PAIRED_CRITIC_STUDY)
    with_mix = with_mix / "claims.csv"
    if len(apart) and with_mix.exists():
        other = pd.read_csv(with_mix, keep_default_na=False)
        other = other[other["claim"] == SEPARATION_CLAIM]
        if len(other):
            a, o = apart.iloc[0], other.iloc[0]
            lines += [
                "",
                "What the model does that the paper did not say: under eq. 10 the two "
                "handles' actor experts end apart in "
                f"{k_of_n(int(a['k']), int(a['n']))} seeds (what decides which: the "
                "separation and timeline tables of docs/results/README.md section 3); with "
                "the paired-critic option (not the "
                "paper: the actor gate learns from the critic's posterior too) in "
                f"{k_of_n(int(o['k']), int(o['n']))} (`{PAIRED_CRITIC_STUDY}/claims.csv`). "
                "The studies beyond the paper (above) each judge a claim the paper made "
                "without measuring it, or one it did not make.",
            ]
    return "\n".join(lines) + "\n"


def _two_handle_success(eval_final: pd.DataFrame, cells: pd.DataFrame) -> pd.DataFrame:
    """[seed x condition] final success of the 4-expert rank cells of the two-handle
    experiment (their trained handles)."""
    four = cells[(cells["experiment"] == "two") & (cells["n_experts"] == 4)]
    if "gating" in four:
        four = four[four["gating"] == "rank"]
    ev = eval_final[eval_final["cell_id"].isin(four["cell_id"])]
    if "in_experiment" in ev:
        ev = ev[ev["in_experiment"]]
    return ev.merge(four[["cell_id", "seed"]], on="cell_id").pivot_table(
        index="seed", columns="condition", values="success"
    )


def representative_seed(eval_final: pd.DataFrame, cells: pd.DataFrame) -> int | None:
    """The representative seed (the module's rule): the 4-expert two-handle seed of
    ``cells`` whose final success per handle is nearest the median over seeds."""
    wide = _two_handle_success(eval_final, cells)
    if wide.empty:
        return None
    distance = (wide - wide.median()).abs().sum(axis=1)
    return int(distance.sort_index().idxmin())


def representative(docs: Path) -> str:
    """The representative seed of the paper study (the module's rule), from its committed
    per-seed rows, with its success beside the median over seeds."""
    from mjx_reach.analysis.results import last_tests

    data = paper_rows(docs)
    if not (data / "eval.parquet").exists():
        where = data.relative_to(_root(docs))
        return (
            f"(No committed per-seed rows of the paper study yet, `{where}`: the "
            "representative seed comes with the regeneration.)\n"
        )
    cells = pd.read_parquet(data / "cells.parquet")
    ev = last_tests(pd.read_parquet(data / "eval.parquet"))
    seed = representative_seed(ev, cells)
    if seed is None:
        return "(The paper study has no 4-expert two-handle cell.)\n"
    wide = _two_handle_success(ev, cells)
    median, own = wide.median(), wide.loc[seed]
    parts = ", ".join(
        f"{c} {100 * own[c]:.1f} % (median {100 * median[c]:.1f} %)" for c in sorted(own.index)
    )
    return f"Seed {seed}: {parts}.\n"


def seeds_table(studies_file: Path) -> pd.DataFrame:
    """Which seeds each committed study ran, from the sweep files the studies file lists,
    with the study each one confirms where it is a confirmation."""
    from mjx_reach.sweep.spec import load_spec

    raw = tomllib.loads(Path(studies_file).read_text())
    root = Path(studies_file).resolve().parents[1]
    rows = []
    for study in raw["study"]:
        seeds = load_spec(root / study["sweep"]).seed_list
        rows.append(
            {
                "study": study["name"],
                "seeds": _ranges(seeds),
                "n": len(seeds),
                "role": ROLES.get(study["name"], "study"),
            }
        )
    return pd.DataFrame(rows)


ROLES = {
    "readings_search": "search (the readings)",
    "readings_options": "search (the options)",
    "paper": "confirmation of the readings chosen, on fresh seeds",
    "world_search": "search (the worlds)",
    "world_search_4e": "search (the worlds)",
    "world_search_refine": "search (the worlds)",
    "world_search_three": "search (the worlds)",
    "world_search_4e_rest": "search (the worlds)",
    "world_search_three_rest": "search (the worlds)",
    "world_search_confirm": "confirmation of the best world, on fresh seeds",
    "world_search_confirm_three": "confirmation of the best world, on fresh seeds",
    "paper_like": "Table 1 in the best world, on the confirmation's seeds",
    "accommodation_confirm_first": "confirmation of new skills from old, on fresh seeds",
    "accommodation_confirm": "confirmation of new skills from old, on fresh seeds",
}
"""What a study's seeds are for, where it is a search or a confirmation."""


def _ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 5]`` as ``0-2, 5``."""
    out, run = [], []
    for s in sorted(seeds):
        if run and s == run[-1] + 1:
            run.append(s)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}")
        run = [s]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}")
    return ", ".join(out)


def seeds(docs: Path) -> pd.DataFrame:
    return seeds_table(_studies_file(docs))


def reproduction(docs: Path) -> str:
    """How the committed results were made: the record ``make reproduce`` writes
    (``REPRODUCTION.json``), or that it has not run at one commit yet."""
    path = Path(docs) / "REPRODUCTION.json"
    if not path.exists():
        return (
            "The committed results have not yet been regenerated at one commit: "
            "`docs/results/README.md` names the commit of each study.\n"
        )
    record = json.loads(path.read_text())
    rows = []
    for name, entry in record.get("studies", {}).items():
        made = entry.get("earlier", entry)  # the invocation that ran its sweep
        rows.append(
            {
                "study": name,
                "now": entry.get("state"),
                "sweep ran": made.get("state"),
                "wall (min)": f"{made.get('wall_seconds', 0) / 60:.1f}",
                "expected (min)": "-"
                if made.get("expected_seconds") is None
                else f"{made['expected_seconds'] / 60:.1f}",
                "measured (replicate-steps/s)": "-"
                if not made.get("replicate_steps_run") or not made.get("wall_seconds")
                else f"{made['replicate_steps_run'] / made['wall_seconds']:,.0f}",
                "results' code": entry.get("results_code") or "-",
            }
        )
    from mjx_reach.analysis.format import markdown_table

    sittings = len(record.get("earlier_invocations", [])) + 1
    head = (
        f"Last invocation at commit `{record.get('commit')}`"
        + (" (with uncommitted changes, listed in the record)" if record.get("dirty") else "")
        + f"; status {record.get('status')}; command `{record.get('command')}`; "
        f"{sittings} invocations in the record. Wall time: of the invocation that ran the "
        "sweep, its report included; expected: what that invocation printed first (by code "
        "older than the measured estimates of 2026-12-20, the replicate-steps it had to run "
        "over the benchmark's best throughput; by later "
        "code, over the study's own measured rate, or the pooled rate of the measured "
        "studies); measured: the replicate-steps it ran over its wall time, the rate the next "
        "estimate uses.\n\n"
    )
    return head + markdown_table(pd.DataFrame(rows)) + "\n" + _check_times(Path(docs))


def _check_times(docs: Path) -> str:
    """The last recorded reproduce-check's time (``CHECK_TIMES.json``), or that none is."""
    path = docs / "CHECK_TIMES.json"
    if not path.exists():
        return (
            "\nNo whole reproduce-check has been timed yet (`reproduce check "
            "--record-times`): its expected time is the benchmark's, a lower bound.\n"
        )
    times = json.loads(path.read_text())
    machine = times.get("machine") or {}
    where = ", ".join(
        str(v)
        for v in (
            machine.get("cpu_count") and f"{machine['cpu_count']} CPUs",
            machine.get("processor"),
        )
        if v
    )
    return (
        f"\nThe reproduce-check last took {times['wall_seconds'] / 60:.1f} min "
        + (f"in {times['jobs']} workers" if times.get("jobs", 1) > 1 else "in one process")
        + f", {len(times.get('studies', {}))} studies"
        + {
            "empty": ", from an empty compilation cache (every program compiled)",
            "warm": ", with a warm compilation cache",
            "off": ", with the compilation cache off",
        }.get(str(times.get("compilation_cache")), "")
        + ", at commit "
        f"`{str(times.get('commit'))[:12]}` on {times.get('date')}"
        + (f" ({where})" if where else "")
        + "; the next check's expected time is computed from it.\n"
    )


def verdict_rule(docs: Path) -> str:
    return VERDICT_RULE + "\n"


def manifest_commit(rows: Path) -> str:
    """The short commit a directory of per-seed rows ran at (its manifest), ``(dirty)``
    after it where the package was not the commit's; ``-`` where none is named."""
    manifest = json.loads((Path(rows) / "manifest.json").read_text())
    code = manifest.get("environment", {}).get("code") or {}
    commit = str(code.get("commit") or "")[:7]
    if not commit:
        return "-"
    return commit if package_as_committed(code) else commit + " (dirty)"


def _code_of(root: Path, study: dict) -> str:
    """The commit a study's committed results ran at: its per-seed rows' manifest, else
    its report's ``- code:`` line; ``-`` where neither is committed."""
    rows = _rows_dir(study)
    if rows and (root / rows / "manifest.json").exists():
        return manifest_commit(root / rows)
    report = root / study["report"] / "report.md" if study.get("report") else None
    if report is not None and report.exists():
        for line in report.read_text().splitlines():
            if line.startswith("- code: "):
                return line.removeprefix("- code: ").removeprefix("commit ")[:7]
    return "-"


def studies_index(docs: Path) -> pd.DataFrame:
    """Every committed study (``sweeps/studies.toml``): its sweep, report, seeds, the
    commit its committed results ran at, and whether its per-seed rows are committed."""
    studies_file = _studies_file(docs)
    root = studies_file.parents[1]
    raw = tomllib.loads(studies_file.read_text())
    seeds = seeds_table(studies_file).set_index("study")
    rows = []
    for study in raw["study"]:
        rows_dir = _rows_dir(study)
        rows.append(
            {
                "study": study["name"],
                "sweep": f"`{Path(study['sweep']).name}`",
                "report": f"`{Path(study['report']).name}/`" if study.get("report") else "-",
                "seeds": seeds.loc[study["name"], "seeds"],
                "results' commit": _code_of(root, study),
                "per-seed rows": "yes"
                if rows_dir and (root / rows_dir / "cells.parquet").exists()
                else "not yet",
            }
        )
    return pd.DataFrame(rows)


PROSE = {
    "article-abstract": abstract,
    "article-verdict-rule": verdict_rule,
    "article-representative": representative,
    "article-discussion": discussion,
    "article-reproduction": reproduction,
}
"""The article's blocks of sentences, by name."""
TABLES = {
    "article-verdicts": verdict_table,
    "article-claims": claims_by_result,
    "article-seeds": seeds,
}
"""The article's tables, by name."""
