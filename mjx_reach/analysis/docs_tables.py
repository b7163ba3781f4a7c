"""The summary tables of ``docs/results/README.md``, generated from the CSV tables that
the reports committed under ``docs/results/`` (no results directory needed, no JAX).

``python -m mjx_reach.analysis.docs_tables docs/results`` rewrites every marked block
``<!-- generated: NAME -->`` ... ``<!-- end -->`` of ``docs/results/README.md`` with the
table NAME built from the CSVs; ``--check`` only reports (exit 1) the blocks that differ.
A figure in that README's prose comes from one of these tables or from a committed CSV
named beside it.

The committed CSVs hold the reports' formatted cells ("87.6 [70.4, 96.5] (n=32)"); the
tables here select and join them and drop the repeated ``(n=...)``, nothing more, except
where a table derives a number: the Wilson interval of a k-of-n count, the union of the
two "apart at the end" counts of ``separation.csv``, and the ability A at a time (the
linear schedule of docs/model.md section 6 from its defaults).
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from mjx_reach.analysis import stats
from mjx_reach.analysis.format import markdown_table
from mjx_reach.analysis.paper import TABLE1, paper_success
from mjx_reach.core.atomic import atomic_write_text
from mjx_reach.core.names import EXPERIMENTS, NETWORKS, RANK, RANK_AND_SOFTMAX

README = "README.md"
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end -->)", re.S)
ABILITY_START, ABILITY_END = 0.1, 0.9
"""docs/model.md section 6: A rises linearly from 0.1 to 0.9 over training (the defaults
``ability_start``, ``ability_end``; ``tests/test_results_docs.py`` checks them against the
model's)."""


def _csv(docs: Path, path: str) -> pd.DataFrame:
    return pd.read_csv(docs / path, keep_default_na=False)


def _short(text) -> str:
    """A report's cell without its ``(n=...)``."""
    return re.sub(r" \(n=\d+\)$", "", str(text))


def _k_of_n(k: int, n: int) -> str:
    p = stats.proportion_of(k, n)
    return f"{k}/{n} [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}]%"


def _success(summary: pd.DataFrame, experiment, model, condition, column="IQM % [95% CI]"):
    row = summary[
        (summary["experiment"] == experiment)
        & (summary["model"] == model)
        & (summary["condition"] == condition)
    ]
    return _short(row[column].iloc[0]) if len(row) else "-"


# ------------------------------------------------------------------ section 1
VACUOUS_KEYS = ("one 4E: one actor expert", "one 4E: one critic expert")
"""The readings table's columns of :data:`RANK_VACUOUS`."""


def _iqm(summary: pd.DataFrame, experiment: str, model: str) -> str:
    return " / ".join(
        _success(summary, experiment, model, c).split(" ")[0] for c in EXPERIMENTS[experiment]
    )


def _readings(docs: Path, directory: str, experiments=("two", "three")) -> pd.DataFrame:
    """A readings table (``DIR/readings.csv``) with the IQMs of ``DIR/summary.csv`` and
    the claims held recounted without the two rank-vacuous claims."""
    table = _csv(docs, f"{directory}/readings.csv")
    summary = _csv(docs, f"{directory}/summary.csv")
    rows = []
    for _, r in table.iterrows():
        model = f"4E {r['gating']} {r['variant']}"
        row = {"variant": r["variant"], "gating": r["gating"]}
        for experiment in experiments:
            conditions = "/".join(c[0].upper() for c in EXPERIMENTS[experiment])
            row[f"{experiment} 4E IQM ({conditions})"] = _iqm(summary, experiment, model)
            key = "two 4E both >= 85%" if experiment == "two" else "three 4E all >= 85%"
            row[key] = r[key]
            if experiment == "two":
                row["two 4E actors differ"] = r["two 4E actors differ"]
                if "two 1E <= 50% on one" in r:
                    row["two 1E <= 50% on one"] = r["two 1E <= 50% on one"]
        held, judged = _held(r["claims held"])
        vacuous = [r[k] for k in VACUOUS_KEYS if k in r]
        held_now = held - sum(v.endswith("+") for v in vacuous)
        row["claims held (committed)"] = r["claims held"]
        row["without the rank-vacuous two"] = f"{held_now}/{judged - len(vacuous)}"
        rows.append(row)
    return pd.DataFrame(rows)


def readings_search(docs: Path) -> pd.DataFrame:
    """Stage 1 of the readings search (``readings_search/``)."""
    return _readings(docs, "readings_search")


def readings_options(docs: Path) -> pd.DataFrame:
    """Stage 2 (``readings_options/``: 4E rank, two and three handles)."""
    return _readings(docs, "readings_options")


# ------------------------------------------------------------------ section 2
def table1(docs: Path) -> pd.DataFrame:
    """Table 1: the paper's against the literal reading, the default and the paired
    critic (``paper_literal/``, ``paper/``, ``critic_mix/`` summary.csv)."""
    literal = _csv(docs, "paper_literal/summary.csv")
    default = _csv(docs, "paper/summary.csv")
    mix = _csv(docs, "critic_mix/summary.csv")
    rows = []
    for experiment, condition in TABLE1:
        rows.append(
            {
                "experiment": experiment,
                "condition": condition,
                "paper 1E": paper_success(experiment, condition, 1).rstrip("%"),
                "literal 1E": _success(literal, experiment, "1E rank", condition),
                "default 1E": _success(default, experiment, "1E rank", condition),
                "paper 4E": paper_success(experiment, condition, 4).rstrip("%"),
                "literal 4E": _success(literal, experiment, "4E rank", condition),
                "**default 4E**": _success(default, experiment, "4E rank", condition),
                "default + paired critic 4E (not the paper)": _success(
                    mix, experiment, "4E rank", condition
                ),
            }
        )
    return pd.DataFrame(rows)


def one_expert(docs: Path) -> pd.DataFrame:
    """The 1-expert model under the default, per handle (``paper/summary.csv``): mean,
    IQM, seeds >= 85% and <= 50%."""
    s = _csv(docs, "paper/summary.csv")
    s = s[s["model"] == "1E rank"]
    rows = []
    for _, r in s.iterrows():
        n = int(r["seeds"])
        rows.append(
            {
                "experiment": r["experiment"],
                "condition": r["condition"],
                "mean %": r["mean %"],
                "IQM % [95% CI]": _short(r["IQM % [95% CI]"]),
                "seeds >= 85% [Wilson 95% CI]": _k_of_n(int(r["seeds >= 85%"]), n),
                "seeds <= 50% [Wilson 95% CI]": _k_of_n(int(r["seeds <= 50%"]), n),
            }
        )
    return pd.DataFrame(rows)


RANK_VACUOUS = (
    "one handle, 4 experts: mainly one actor expert",
    "one handle, 4 experts: mainly one critic expert",
)
"""The claims the committed reports judged on the largest final gate, which rank gating
holds at 0.834 (b = 6, E = 4) whatever was learned; ``claims.py`` now judges them on the
allocation's stability over training (curves.parquet, not committed)."""


def claims(docs: Path) -> pd.DataFrame:
    """The claims under the literal reading, the default and the paired critic
    (``paper_literal/``, ``paper/``, ``critic_mix/`` claims.csv): our value and verdict."""
    frames = {
        "literal": _csv(docs, "paper_literal/claims.csv"),
        "**default** (the paper's eq. 10)": _csv(docs, "paper/claims.csv"),
        "default + paired critic (not the paper)": _csv(docs, "critic_mix/claims.csv"),
    }
    order = list(dict.fromkeys(c for f in frames.values() for c in f["claim"]))
    rows = []
    for claim in order:
        row = {"claim (32 seeds)": claim}
        vacuous = claim in RANK_VACUOUS
        for label, f in frames.items():
            hit = f[f["claim"] == claim]
            verdict = hit["verdict"].iloc[0] if len(hit) else ""
            if vacuous:
                verdict = f"{verdict} (a measure that cannot fail; not counted)"
            row[label] = f"{_short(hit['ours'].iloc[0])}: {verdict}" if len(hit) else "-"
        rows.append(row)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ section 3
def separation(docs: Path) -> pd.DataFrame:
    """Step 0's allocation against the final one (``paper/separation.csv``, and the
    search seeds' row of ``readings_search/separation.csv`` for the default reading)."""
    paper = _csv(docs, "paper/separation.csv").assign(seeds_of="paper/ (0-31)")
    search = _csv(docs, "readings_search/separation.csv")
    search = search[search["model"] == "4E rank calibrated"].assign(
        seeds_of="readings_search/ (1000-1015)"
    )
    frame = pd.concat([paper, search], ignore_index=True)
    columns = ["seeds_of", *[c for c in frame.columns if c != "seeds_of"]]
    return frame[columns].rename(columns={"seeds_of": "seeds"})


def timeline(docs: Path) -> pd.DataFrame:
    """When the two-handle actor allocation settles (``paper/allocation_timeline.csv``),
    with the ability A at that time (A rises linearly from 0.1 to 0.9 over 8000 s)."""
    t = _csv(docs, "paper/allocation_timeline.csv")
    seconds = t["last change of the allocation (s, median)"].astype(float)
    a = ABILITY_START + (ABILITY_END - ABILITY_START) * seconds / 8000.0
    return t.assign(**{"A then": [f"{v:.2f}" for v in a]})


# ------------------------------------------------------------------ section 4
def ablation(docs: Path) -> pd.DataFrame:
    """Rank against softmax (``gating_ablation/ablation.csv``): success rows."""
    a = _csv(docs, "gating_ablation/ablation.csv")
    a = a[~a["condition"].str.startswith("(")]
    return pd.DataFrame(
        {
            "experiment": a["experiment"],
            "condition": a["condition"],
            "rank IQM %": a["rank IQM %"].map(_short),
            "softmax IQM %": a["softmax IQM %"].map(_short),
            "P(rank > softmax)": a["P(rank > softmax)"],
        }
    )


def knockouts(docs: Path) -> pd.DataFrame:
    """Top actor expert removed (``gating_ablation/knockouts.csv``)."""
    k = _csv(docs, "gating_ablation/knockouts.csv")
    k = k[k["removed"] == NETWORKS[0]]  # the actor
    rows = []
    for (experiment, condition), g in k.groupby(["experiment", "condition"], sort=False):
        row = {"experiment": experiment, "condition": condition}
        for gating in RANK_AND_SOFTMAX:
            r = g[g["model"] == f"4E {gating}"].iloc[0]
            row[f"{gating}: intact -> knocked out (kept)"] = (
                f"{r['intact %'].split(' ')[0]} -> {r['knocked out %'].split(' ')[0]} "
                f"({_short(r['kept, IQM [CI]'])})"
            )
        rank = g[g["model"] == f"4E {RANK}"].iloc[0]
        row["P(rank keeps more)"] = rank["P(rank keeps more than softmax)"]
        rows.append(row)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ section 5
def sequential(docs: Path) -> pd.DataFrame:
    """Success after each phase, mean over seeds (``sequential/phase_matrix.csv``), with
    forgetting and forward transfer, IQM [95% CI] (``sequential/continual.csv``)."""
    m = _csv(docs, "sequential/phase_matrix.csv")
    c = _csv(docs, "sequential/continual.csv")
    rows = []
    for (sequence, model), g in m.groupby(["sequence", "model"], sort=False):
        skills = c[(c["sequence"] == sequence) & (c["model"] == model)].sort_values("phase")
        first, second = skills["skill"].tolist()
        after = [g[g["after phase"].str.startswith(f"{i} ")].iloc[0] for i in (1, 2)]
        rows.append(
            {
                "order": sequence.replace("-then-", " -> "),
                "model": model,
                "after phase 1: first / second handle": f"{after[0][first]:.1f} / "
                f"{after[0][second]:.1f}",
                "after phase 2: first / second": f"{after[1][first]:.1f} / {after[1][second]:.1f}",
                "F of the first skill": skills.iloc[0]["forgetting F (points), IQM [CI]"],
                "FT of the second skill": skills.iloc[1]["forward transfer FT, IQM [CI]"],
            }
        )
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ section 6
def _apart(separation: pd.DataFrame, experiment: str, model: str) -> str:
    row = separation[(separation["experiment"] == experiment) & (separation["model"] == model)]
    if not len(row):
        return "-"
    r = row.iloc[0]
    a = int(r["of those, apart at the end"].split("/")[0])
    b = int(r["merged at step 0, apart at the end"].split("/")[0])
    return f"{a + b}/{int(r['seeds'])}"


def _joint_bounds(counts: list[str], n: int) -> str:
    """Seeds with every handle >= 85%, bounded from the per-handle counts alone (the
    committed tables hold no per-seed rows): from ``max(0, sum - (C - 1) n)`` to the
    smallest count (Frechet's bounds)."""
    if "-" in counts:
        return "-"
    k = [int(c) for c in counts]
    low, high = max(0, sum(k) - (len(k) - 1) * n), min(k)
    return f"{low}/{n}" if low == high else f"{low}-{high} of {n}"


def capacity(docs: Path) -> pd.DataFrame:
    """Worst handle and experts in use against E (``experts/``) and b (``rank_base/``):
    capacity.csv, seeds >= 85% per handle (summary.csv) and seeds whose handles end with
    different top actor experts (separation.csv)."""
    rows = []
    for directory, label in (("experts", "E"), ("rank_base", "b")):
        cap = _csv(docs, f"{directory}/capacity.csv")
        summary = _csv(docs, f"{directory}/summary.csv")
        sep = _csv(docs, f"{directory}/separation.csv")
        for experiment in ("two", "three"):
            for _, r in cap[cap["experiment"] == experiment].iterrows():
                e, b = int(r["experts E"]), str(r["rank base b"])
                if label == "b" and b == "6":
                    continue  # the experts sweep's E = 4, b = 6 row (the same replicates)
                model = f"{e}E rank" + (f" rank_base={b}" if label == "b" else "")
                counts = [
                    _success(summary, experiment, model, c, "seeds >= 85%")
                    for c in EXPERIMENTS[experiment]
                ]
                reach = " / ".join(counts)
                n = int(r["seeds"])
                rows.append(
                    {
                        "experiment": experiment,
                        "E": e,
                        "b": b,
                        "worst handle %": r["worst handle %"],
                        "seeds >= 85% per handle ("
                        + " / ".join(c[0].upper() for c in EXPERIMENTS["three"])
                        + " or L / R)": reach,
                        "every handle >= 85% (bounds)": _joint_bounds(counts, n),
                        "actor experts apart": "-" if e == 1 else _apart(sep, experiment, model),
                        "actor experts in use": r["actor experts in use"].split(" ")[0],
                    }
                )
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ section 7
def after_linalg(docs: Path) -> pd.DataFrame:
    """``paper.toml`` at 3f23ce8 against its rerun at 69878f0
    (``paper_after_linalg/success_side_by_side.csv``)."""
    t = _csv(docs, "paper_after_linalg/success_side_by_side.csv")
    for column in t.columns:
        if column.endswith("IQM %"):
            t[column] = t[column].map(_short)
    return t.drop(columns=["gating"])


# ------------------------------------------------------------------ section 8
def diagnosis(docs: Path) -> pd.DataFrame:
    """The actor-gate step traces (``diagnosis/summary.csv``, blocks of 1000 steps):
    ranges over seeds and blocks, and at the last block the seeds whose two handles share
    a top actor expert and the range of the potential margins."""
    d = _csv(docs, "diagnosis/summary.csv")
    rows = []
    for model, g in d.groupby("model", sort=False):
        last = g[g["steps"] == g["steps"].iloc[-1]]
        margins = pd.concat([last["margin_left"], last["margin_right"]])

        def span(column, digits=3, frame=g):
            return f"{frame[column].min():.{digits}f}-{frame[column].max():.{digits}f}"

        rows.append(
            {
                "model": model,
                "seeds": g["seed"].nunique(),
                "executed action to posture": span("exec_to_posture"),
                "executed action to the actor's": span("exec_to_action"),
                "spread of the experts' distances": span("expert_distance_spread", 4),
                f"last block ({last['steps'].iloc[0]}): handles share a top actor expert": (
                    f"{int((last['top_left'] == last['top_right']).sum())}/{len(last)}"
                ),
                "last block: potential margins": f"{margins.min():.2f}-{margins.max():.2f}",
            }
        )
    return pd.DataFrame(rows)


def worlds_robustness(docs: Path) -> pd.DataFrame:
    """Findings x geometries (``worlds/robustness.csv``): k/n seeds [95% Wilson] %."""
    from mjx_reach.analysis import worlds

    table = pd.read_csv(docs / "worlds" / "robustness.csv")
    return worlds.robustness_matrix(table).reset_index()


def worlds_verdicts(docs: Path) -> pd.DataFrame:
    """Which findings hold in every geometry (``worlds/robustness_verdicts.csv``)."""
    return _csv(docs, "worlds/robustness_verdicts.csv")


def worlds_away(docs: Path) -> pd.DataFrame:
    """Success at untrained handles 30+ degrees from every trained one
    (``worlds/generalisation_away.csv``), IQM [95% CI] %."""
    from mjx_reach.analysis import worlds

    return worlds.away_matrix(
        pd.read_csv(docs / "worlds" / "generalisation_away.csv")
    ).reset_index()


def accommodation_recruitment(docs: Path) -> pd.DataFrame:
    """Recruitment classes per model and delta (``accommodation/accommodation_fractions.csv``):
    k/n seeds [95% Wilson] % per class."""
    frac = pd.read_csv(docs / "accommodation" / "accommodation_fractions.csv")
    rows = []
    for (model, delta), g in frac.groupby(["model", "delta"], sort=False):
        row = {"model": model, "delta (deg)": f"{delta:g}"}
        for _, r in g.iterrows():
            row[r["class"]] = _k_of_n(int(r["k"]), int(r["n"]))
        rows.append(row)
    return pd.DataFrame(rows)


def accommodation_transfer(docs: Path) -> pd.DataFrame:
    """Transfer, time to 85 %, forgetting and the new skill's knock-out per model and
    delta (``accommodation/accommodation_transfer.csv``), IQM [95% CI]."""
    t = _csv(docs, "accommodation/accommodation_transfer.csv")
    columns = [
        "model",
        "delta (deg)",
        "new before %",
        "new at end %",
        "fresh at end %",
        "forward transfer FT",
        "time to 85 % (s)",
        "fresh time to 85 % (s)",
        "reached 85 %",
        "fresh reached 85 %",
        "forgetting F (points)",
        "new skill kept without its top actor",
    ]
    return t[columns]


def accommodation_verdicts(docs: Path) -> pd.DataFrame:
    """The framing's claims per model (``accommodation/accommodation_verdicts.csv``)."""
    return _csv(docs, "accommodation/accommodation_verdicts.csv")


def gating_zoo(docs: Path) -> pd.DataFrame:
    """Issue 28's headline (``gating_zoo/gating_zoo_headline.csv``): per experiment and gate,
    actor experts apart (and at step 0), every handle learned, the worst handle."""
    h = _csv(docs, "gating_zoo/gating_zoo_headline.csv")
    columns = [
        "experiment",
        "model",
        "actor experts apart",
        "apart at step 0",
        "allocation = step 0's",
        "every handle >= 85 %",
        "worst handle %, IQM",
        "kept after knock-out, IQM",
    ]
    out = h[columns].copy()
    for column in columns[2:6]:
        out[column] = out[column].map(lambda s: s.replace(" seeds", ""))
    return out


def extract_table(report: Path, heading: str) -> pd.DataFrame:
    """The first markdown table under ``heading`` in a committed report.md (for tables a
    report printed but did not save as CSV: ``gating_ablation/ablation.csv`` was made so,
    from the report of 3f23ce8 / 9111b70; reports since save it themselves)."""
    lines = Path(report).read_text().splitlines()
    start = lines.index(heading)
    rows = []
    for line in lines[start + 1 :]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return pd.DataFrame(rows[2:], columns=rows[0])


def _world_search_inputs(docs: Path, stage: str):
    """The world search's per-seed rows of ``stage`` (``search`` or ``confirmation``) and
    the worlds' shapes, from ``world_search/``'s committed CSVs."""
    from mjx_reach.analysis import world_search as ws

    seeds = pd.read_csv(docs / "world_search" / f"{stage}_seeds.csv")
    three_path = docs / "world_search" / f"{stage}_three_seeds.csv"
    three = pd.read_csv(three_path) if three_path.exists() else None
    worlds = pd.read_csv(docs / "world_search" / f"{stage}_worlds.csv")
    shapes = worlds[[c for c in worlds.columns if c in ws.SHAPE_COLUMNS]]
    return ws.ranked(ws.world_table(seeds, shapes, three))


def world_search(docs: Path) -> pd.DataFrame:
    """Issue 29's search, best worlds first (recounted from
    ``world_search/search_seeds.csv`` and ``search_three_seeds.csv``)."""
    from mjx_reach.analysis import world_search as ws

    return ws.display_table(_world_search_inputs(docs, "search"))


def world_search_confirmation(docs: Path) -> pd.DataFrame:
    """Issue 29's confirmation on fresh seeds (``world_search/confirmation_seeds.csv``)."""
    from mjx_reach.analysis import world_search as ws

    return ws.display_table(_world_search_inputs(docs, "confirmation"))


def world_search_table1(docs: Path) -> pd.DataFrame:
    """Table 1 in the named world ``paper_like``, recomputed from the per-seed data under
    ``world_search/data/`` (its one-handle run and the confirmation's cells)."""
    from mjx_reach.analysis import world_search as ws

    data = docs / "world_search" / "data"
    return ws.table1_there(
        [data / n for n in ("paper_like", "world_search_confirm", "world_search_confirm_three")]
    )


DEFAULT_READING = "calibrated"
"""The variant of the readings search that is the package's default (docs/model.md
section 9: ``noise_reading = "calibrated"``, ``noise_max = 10``)."""
DEFAULT_OPTIONS = "default"
"""The variant of the options search (stage 2) that is the package's default."""


def _held(value: str) -> tuple[int, int]:
    held, judged = (int(v) for v in value.split("/"))
    return held, judged


def _ranked(table: pd.DataFrame, default: str) -> tuple[str, str, list[str]]:
    """(the readings that hold the most claims, the default's standing) in words, and
    those readings."""
    counts = {r["variant"]: _held(r["claims held"]) for _, r in table.iterrows()}
    best = max(h for h, _ in counts.values())
    winners = [v for v, (h, _) in counts.items() if h == best]
    judged = counts[default][1]
    first = " and ".join(f"*{v}*" for v in winners) + f" ({best} of {judged})"
    above = sum(1 for h, _ in counts.values() if h > counts[default][0])
    if default in winners:
        standing = f"the default, *{default}*, is {'one of them' if len(winners) > 1 else 'it'}"
    else:
        verb = "holds" if above == 1 else "hold"
        standing = (
            f"the default, *{default}*, holds {counts[default][0]}, and "
            f"{above} of the {len(counts)} {verb} more"
        )
    return first, standing, winners


def readings_choice(docs: Path) -> str:
    """The search's criterion (docs/model.md section 9) applied to the committed readings
    tables: which reading and which of the paper's options hold the most claims under the
    paper's model (rank gating, eq. 10), and where the defaults stand."""
    search = _csv(docs, "readings_search/readings.csv")
    search = search[search["gating"] == "rank"]
    first, standing, winners = _ranked(search, DEFAULT_READING)
    options = _csv(docs, "readings_options/readings.csv")
    options = options[options["gating"] == "rank"]
    paper = options[~options["variant"].isin(NOT_THE_PAPER)]
    first_option, standing_option, _ = _ranked(paper, DEFAULT_OPTIONS)
    others = options[options["variant"].isin(NOT_THE_PAPER)]
    beyond = ", ".join(f"*{r['variant']}* {r['claims held']}" for _, r in others.iterrows())
    seeds = pd.read_parquet(
        Path(docs) / "readings_search" / "data" / "readings_search" / "cells.parquet"
    )["seed"]
    from mjx_reach.analysis.article import manifest_commit

    commit = manifest_commit(Path(docs) / "readings_search" / "data" / "readings_search")
    where = f"results of commit {commit}, {seeds.nunique()} seeds"
    kept = DEFAULT_READING in winners
    order = (
        "as its first run did"
        if kept
        else (
            "where its first run, at d7667b3 (other code, the same seeds), put "
            f"*{DEFAULT_READING}* first. So the search's order is not robust: rerun at another "
            "commit on the same seeds, it changed; the defaults are kept, since every "
            "committed study ran under them"
        )
    )
    return (
        f"**The criterion applied to the committed search** ({where} "
        f"{seeds.min()}-{seeds.max()}): under the paper's model (rank gating, eq. 10) the "
        f"claims are held most by {first}; {standing}, {order}. Among the paper's options "
        f"(stage 2, the same seeds) they are held most by {first_option}; {standing_option}"
        + (f"; the paired critic, not the paper, holds {beyond}" if beyond else "")
        + ".\n"
    )


NOT_THE_PAPER = ("mix-0.5", "mix-1")
"""The options search's variants that are not the paper's model (the paired critic,
``actor_gate_critic_mix``): not candidates for the default."""


def world_search_prose(docs: Path) -> str:
    """Issue 29's headline in sentences, every number recounted from the per-seed CSVs."""
    from mjx_reach.analysis import world_search as ws

    lines = ws.verdict_lines(_world_search_inputs(docs, "search"), "Search")
    if (docs / "world_search" / "confirmation_seeds.csv").exists():
        lines += ws.verdict_lines(_world_search_inputs(docs, "confirmation"), "Confirmation")
    return "\n".join(lines) + "\n"


def world_search_readme(docs: Path) -> str:
    """The world search in one paragraph for the repository's README."""
    from mjx_reach.analysis import world_search as ws

    search = _world_search_inputs(docs, "search")
    lines = [
        "**Is there a world in which the paper's Table 1 holds?** (`docs/results/README.md` "
        f"section 13, `sweeps/world_search*.toml`, {len(search)} worlds searched: the pair of "
        "handles' separation and rotation around the cup, two handle distances; 16 search "
        "seeds each, the best confirmed on 32 fresh seeds)"
    ]
    lines += ws.verdict_lines(search, "Search")
    if (docs / "world_search" / "confirmation_seeds.csv").exists():
        lines += ws.verdict_lines(_world_search_inputs(docs, "confirmation"), "Confirmation")
    return "\n".join(lines) + "\n"


BENCH = "bench"
"""docs/bench/, beside docs/results/: the last full ``mjx-reach bench --out docs/bench``."""


def _bench_record(docs: Path, name: str = "bench.json") -> dict:
    """A committed record of ``mjx-reach bench`` under docs/bench/ (``bench.json``, a kept
    earlier run, ``sweep.json``, ``suite.json``)."""
    return json.loads((Path(docs).parent / BENCH / name).read_text())


def bench_targets(docs: Path, run: str = "bench.json") -> pd.DataFrame:
    """Issue 27's targets against a committed bench run (``docs/bench/bench.json``, the
    latest, or an earlier ``run`` kept beside it): the measured figure, the target and
    whether it is met."""
    result = _bench_record(docs, run)
    s, b = result["summary"], result["breakdown"]
    best_one = max(result["training"], key=lambda r: r["one_device"])
    best_peer_one = max(result["peer"], key=lambda r: r["one_process"])
    chunked = f", each device {s['best_chunk']} at a time" if s.get("best_chunk") else ""
    b64 = result.get("breakdown_64")
    at_64 = f" ({b64['step_over_parts']:.2f}x at batch 64)" if b64 else ""
    agent_64 = f" ({b64['agent_over_floor']:.2f}x at batch 64)" if b64 else ""
    rows = [
        (
            "the package's best over the peer's best, all cores each",
            f"{s['best_replicate_steps_per_s']:,.0f} / {s['best_peer_replicate_steps_per_s']:,.0f}"
            f" rs/s = {s['speedup_over_peer']:.2f}x (batch {s['best_batch']}{chunked})",
            ">= 3x",
            s["speedup_over_peer"] >= 3.0,
        ),
        (
            "one core against one core",
            f"{best_one['one_device']:,.0f} / {best_peer_one['one_process']:,.0f} rs/s = "
            f"{s['speedup_over_peer_one_core']:.2f}x",
            ">= 3x",
            s["speedup_over_peer_one_core"] >= 3.0,
        ),
        (
            f"the whole step over the sum of its parts (batch {b['batch']}, one device)",
            f"{b['step_over_parts']:.2f}x{at_64}",
            "<= 1.2x",
            b["step_over_parts"] <= 1.2,
        ),
        (
            f"the agent over the floor kernel (batch {b['batch']})",
            f"{b['agent_over_floor']:.2f}x{agent_64}",
            "<= 1.2x",
            b["agent_over_floor"] <= 1.2,
        ),
        (
            "cold compile of the training chunk",
            f"{result['compile']['cold']['compile_s']:.1f} s",
            "<= 8 s",
            result["compile"]["cold"]["compile_s"] <= 8.0,
        ),
    ]
    sweep_path = Path(docs).parent / BENCH / "sweep.json"
    if (
        run == "bench.json" and sweep_path.exists()
    ):  # mjx-reach bench --sweep sweeps/paper.toml --sweep-only
        sweep = json.loads(sweep_path.read_text())["sweep"]
        rows.append(
            (
                f"`{sweep['spec']}` end to end, before and after the runner's chunks",
                f"{sweep['before_wall_s'] / 60:.1f} -> {sweep['after_wall_s'] / 60:.1f} min "
                f"= {sweep['speedup']:.2f}x",
                "measured before and after",
                None,
            )
        )
    return pd.DataFrame(
        [
            (what, measured, target, "measured" if met is None else "met" if met else "not met")
            for what, measured, target, met in rows
        ],
        columns=["target (issue 27)", f"measured ({result['date']})", "target", ""],
    )


def bench_chunks(docs: Path) -> pd.DataFrame:
    """The committed bench run's training at the sweeps' batch with each device's
    replicates all at once and in chunks (``chunks`` of ``docs/bench/bench.json``), every
    round and the best, against the unchunked best of the batch table."""
    from mjx_reach.tools.bench import ALL_AT_ONCE, chunk_label, chunk_order

    result = _bench_record(docs)
    c = result["chunks"]
    rows = []
    for name in chunk_order(c["rounds"]):
        rounds = c["rounds"][name]
        rows.append(
            {
                "a device's replicates at a time": chunk_label(name)
                + (" (the runner's)" if str(c["runner_chunk"]) == name else ""),
                "rounds (replicate-steps/s)": ", ".join(f"{r:,.0f}" for r in rounds),
                "best": f"{c['best'][name]:,.0f}",
                "over all at once": f"{c['best'][name] / c['best'][ALL_AT_ONCE]:.2f}x",
            }
        )
    return pd.DataFrame(rows)


def suite_files(docs: Path, top: int = 12) -> pd.DataFrame:
    """Where the committed ``mjx-reach bench --suite`` run's suite spent its time, by test
    file, the most first (``files`` of ``docs/bench/suite.json``,
    :func:`mjx_reach.tools.compile_log.summarise`); the rest of the files summed in a
    last row."""
    files = _bench_record(docs, "suite.json")["suite"].get("files") or []
    if not files:
        raise ValueError("docs/bench/suite.json has no files: rerun mjx-reach bench --suite")
    columns = {
        "tests_s": "its tests (s, both workers)",
        "compiled": "programs compiled",
        "compile_s": "compiling (s)",
        "cache_hits": "from the cache",
        "trace_s": "tracing and lowering (s)",
    }
    rest = files[top:]
    shown = files[:top] + (
        [{"file": f"the other {len(rest)} files", **{k: sum(r[k] for r in rest) for k in columns}}]
        if rest
        else []
    )
    rows = []
    for r in shown:
        row = {"test file": r["file"].removeprefix("tests/")}
        for key, label in columns.items():
            row[label] = f"{r[key]:,.0f}" if isinstance(r[key], float) else f"{r[key]:,}"
        rows.append(row)
    return pd.DataFrame(rows)


def bench_chunks_prose(docs: Path) -> str:
    """docs/bench/README.md's account of the runner's chunks, before their table, from
    the committed bench run (``bench.json``)."""
    result = _bench_record(docs)
    c, floor = result["chunks"], result["breakdown"]["floor"]
    share, chunk = c["batch"] // c["n_devices"], c["runner_chunk"]
    # the floor kernel reads and writes every weight and trace once per replicate-step
    arrays_mb = floor["bytes_per_replicate_step"] / 2 / 1e6
    return (
        f"**What changed: the runner trains each CPU device's replicates {chunk} at a time**\n"
        "(`training.parallel.CPU_CHUNK`). A sweep's batch of up to "
        f"{c['batch']} cells used to run on each device all at once. One replicate's weights "
        f"and traces are about {arrays_mb:.2f} MB (half the bytes the floor kernel moves per "
        f"replicate-step), so a device's {share} replicates stream their arrays from memory "
        f"at every step, while {chunk} stay in the core's cache for a whole window. Inside "
        "the one compiled program, `lax.map` with a batch size runs a device's share chunk "
        f"after chunk: equal chunks, of the size nearest {chunk} that divides the share "
        "(`chunk_size`), so that no remainder compiles a second copy of the step. The "
        "training is bit for bit what it was (`tests/test_sweep.py`: the tiny sweep in chunks "
        "of 2 gives every row of its unchunked run; in chunks of 1, which XLA:CPU compiles "
        "without the batch dimension, it does not). The tests of a batch still run every "
        "replicate at once: in chunks, their float32 rollouts' hand paths round otherwise. "
        "Accelerators get no chunks (`default_chunk`): their throughput grows with the "
        "batch.\n\n"
        f"Training at batch {c['batch']} on {c['n_devices']} devices, a device's replicates "
        "at a time, in alternating rounds (`chunks` in `bench.json`):\n"
    )


def bench_chunks_gain(docs: Path) -> str:
    """What the runner's chunks bought in the committed runs (``bench.json``, and
    ``sweep.json`` with the timed sweep file's own batches:
    :func:`mjx_reach.sweep.plan.plan_batches`), after the chunks' table."""
    from mjx_reach.sweep import load_spec
    from mjx_reach.sweep.plan import plan_batches
    from mjx_reach.tools.bench import chunk_label
    from mjx_reach.training.parallel import MIN_REPLICATES_PER_DEVICE, padded_size

    result, timed = _bench_record(docs), _bench_record(docs, "sweep.json")
    c = result["chunks"]
    share = c["batch"] // c["n_devices"]
    spec = load_spec(Path(docs).parent.parent / timed["sweep"]["spec"])
    n_devices = len(timed["machine"]["devices"])
    shares = sorted(
        {
            padded_size(b.size, n_devices, MIN_REPLICATES_PER_DEVICE) // n_devices
            for b in plan_batches(spec)
        }
    )
    cells = spec.cells()
    one_expert = sum(cell.n_experts == 1 for cell in cells)
    fastest = max(c["best"], key=c["best"].get)
    return (
        f"**What it buys, and what it does not.** At the bench's batch of {c['batch']}, "
        + (
            "the runner's chunks are the fastest row of the table above."
            if fastest == str(c["runner_chunk"])
            else f"the fastest row of the table above is {chunk_label(fastest)}, not the runner's."
        )
        + f" End to end, `{timed['sweep']['spec']}` gained {timed['sweep']['speedup']:.2f}x "
        f"(the targets' last row): its batches put {', '.join(str(n) for n in shares)} "
        f"replicates on each of {n_devices} devices, fewer than the bench's {share}; "
        f"{one_expert} of its {len(cells)} cells have one expert, whose arrays are smaller; "
        "and its tests, compiling and reports are not chunked.\n"
    )


def bench_readme(docs: Path) -> str:
    """README's paragraph on speed, from the committed bench run (``docs/bench/bench.json``)."""
    result = _bench_record(docs)
    s, b = result["summary"], result["breakdown"]
    best_peer_one = max(result["peer"], key=lambda r: r["one_process"])
    best_one = max(result["training"], key=lambda r: r["one_device"])
    linalg = result["linalg_before_after"]
    speedups = [t["speedup"] for t in linalg]
    return (
        f"**Speed** ([`docs/bench/README.md`](docs/bench/README.md), `mjx-reach bench`, the run "
        f"of {result['date']} on this {result['machine']['cpu_count']}-core CPU machine): the "
        f"package's full training step reaches {s['best_replicate_steps_per_s']:,.0f} "
        f"replicate-steps/s (batch {s['best_batch']}, all cores"
        + (f", each device training {s['best_chunk']} at a time" if s.get("best_chunk") else "")
        + "), "
        f"**{s['speedup_over_peer']:.2f}x the strongest CPU peer** we could build (the same "
        "model batched in NumPy float32, MuJoCo stepping the whole batch natively, one process "
        f"per core: {s['best_peer_replicate_steps_per_s']:,.0f}), and "
        f"{s['speedup_over_peer_one_core']:.2f}x it core for core ({best_one['one_device']:,.0f} "
        f"against {best_peer_one['one_process']:,.0f}). At batch {b['batch']} on one device the "
        f"agent alone is {b['agent_over_floor']:.2f}x the floor kernel (every weight and trace "
        f"read and written once), and the whole step {b['step_over_parts']:.2f}x the sum of its "
        "parts (world, perception, agent, the window's draws). MJX's 2 x 2 Cholesky "
        "factorisations, written out in closed form (`mjx_reach/world/linalg.py`), make "
        f"training {min(speedups):.2f}-{max(speedups):.2f}x faster (batches "
        f"{', '.join(str(t['batch']) for t in linalg)}, alternating in the same run).\n"
    )


def suite_readme(docs: Path) -> str:
    """README's sentence on how long the set-up and the suite take, from the committed
    ``mjx-reach bench --suite`` run (``docs/bench/suite.json``)."""
    from mjx_reach.tools.suite import BOUND_S, counts_text, minutes

    result = _bench_record(docs, "suite.json")
    s = result["suite"]
    counts = counts_text(s["counts"])
    within = "within" if round(s["total_s"]) <= BOUND_S else "over"  # as printed
    before = ""
    if "before" in result:
        b = result["before"]
        before = (
            f" In the same run, just before, the suite of `{b['commit'][:7]}` took "
            f"{minutes(b['total_s'])} (the tests {minutes(b['tests_s'])}; "
            f"{counts_text(b['counts'])})."
        )
    return (
        f"On a fresh clone with an empty JAX cache, `{s['target']}` took "
        f"**{minutes(s['total_s'])}**, {within} the project's bound of "
        f"{minutes(BOUND_S)}: the install {minutes(s['install_s'])}, the tests "
        f"{minutes(s['tests_s'])} ({counts}), at commit `{s['commit'][:7]}`, "
        f"{result['date']}, on this {result['machine']['cpu_count']}-core CPU machine "
        "(`mjx-reach bench --suite --out docs/bench`; it clones `HEAD`; this machine's "
        "speed drifts from hour to hour, so a change is timed against its parent in one "
        f"run, `--before REF`).{before} Slow cases "
        "(full-length training, big sweeps) are left out: `.venv/bin/pytest -m slow`; so "
        "are the heavier checks CI runs after it, each of modules the suite exercises on "
        "smaller cases: `make test-integration`.\n"
    )


def suite_target(docs: Path) -> str:
    """docs/bench/README.md's sentence on issue 27's target for the suite, from the
    committed ``mjx-reach bench --suite`` run, for the commit timed and its ``--before``."""
    from mjx_reach.tools.suite import TARGET_S, minutes

    result = _bench_record(docs, "suite.json")

    def verdict(run: dict) -> str:
        met = "met" if round(run["total_s"]) <= TARGET_S else "not met"  # as printed
        return f"{minutes(run['total_s'])} at `{run['commit'][:7]}`, {met}"

    before = ""
    if "before" in result:
        before = f" (before, in the same run: {verdict(result['before'])})"
    return (
        f"Issue 27's target for the suite, a cold `make test` of at most {minutes(TARGET_S)} "
        f"with the install: {verdict(result['suite'])}{before}, in the record of "
        f"{result['date']}.\n"
    )


PROSE: dict[str, Callable[[Path], str]] = {
    "readings-choice": readings_choice,
    "world-search-prose": world_search_prose,
    "world-search-readme": world_search_readme,
    "bench-readme": bench_readme,
    "suite-readme": suite_readme,
    "suite-target": suite_target,
    "bench-chunks-prose": bench_chunks_prose,
    "bench-chunks-gain": bench_chunks_gain,
}
"""Generated blocks of sentences (markdown), by name: their numbers come from code."""


def studies_index(docs: Path) -> pd.DataFrame:
    """Every committed study and the commit its results ran at (``sweeps/studies.toml``;
    :func:`mjx_reach.analysis.article.studies_index`)."""
    from mjx_reach.analysis import article

    return article.studies_index(docs)


TABLES: dict[str, Callable[[Path], pd.DataFrame]] = {
    "studies-index": studies_index,
    "readings-search": readings_search,
    "readings-options": readings_options,
    "table1": table1,
    "one-expert": one_expert,
    "claims": claims,
    "separation": separation,
    "timeline": timeline,
    "ablation": ablation,
    "knockouts": knockouts,
    "sequential": sequential,
    "capacity": capacity,
    "after-linalg": after_linalg,
    "diagnosis": diagnosis,
    "worlds": worlds_robustness,
    "worlds-verdicts": worlds_verdicts,
    "worlds-away": worlds_away,
    "accommodation-recruitment": accommodation_recruitment,
    "accommodation-transfer": accommodation_transfer,
    "accommodation-verdicts": accommodation_verdicts,
    "gating-zoo": gating_zoo,
    "world-search": world_search,
    "world-search-confirmation": world_search_confirmation,
    "world-search-table1": world_search_table1,
    "bench-targets": bench_targets,
    "bench-targets-2026-12-18": functools.partial(bench_targets, run="bench_2026-12-18T0007.json"),
    "bench-chunks": bench_chunks,
    "suite-files": suite_files,
}
"""Every generated table block of docs/results/README.md, by name."""


def _all_blocks() -> tuple[dict, dict]:
    """Every block by name: these and the article's (:mod:`mjx_reach.analysis.article`)."""
    from mjx_reach.analysis import article

    return {**PROSE, **article.PROSE}, {**TABLES, **article.TABLES}


def render(docs: Path, name: str) -> str:
    prose, tables = _all_blocks()
    if name in prose:
        return prose[name](Path(docs))
    return markdown_table(tables[name](Path(docs))) + "\n"


def rewrite(docs: Path, text: str) -> str:
    """``text`` with every generated block rebuilt from the CSVs under ``docs``."""
    prose, tables = _all_blocks()

    def block(match: re.Match) -> str:
        name = match["name"]
        if name not in tables and name not in prose:
            known = sorted([*tables, *prose])
            raise KeyError(f"unknown generated block {name!r}; known: {known}")
        return match.group(1) + render(docs, name) + match.group(4)

    return BLOCK.sub(block, text)


def stale_blocks(docs: Path, text: str) -> list[str]:
    """The names of the blocks of ``text`` that differ from what the CSVs give."""
    return [m["name"] for m in BLOCK.finditer(text) if m["body"] != render(docs, m["name"])]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mjx_reach.analysis.docs_tables", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("docs", type=Path, help="the docs/results directory")
    parser.add_argument("--check", action="store_true", help="report stale blocks, write nothing")
    args = parser.parse_args(argv)
    stale_any = False
    for path in documents(args.docs):
        text = path.read_text()
        if args.check:
            stale = stale_blocks(args.docs, text)
            for name in stale:
                print(f"{path}: block {name!r} differs from the CSVs", file=sys.stderr)
            stale_any = stale_any or bool(stale)
            continue
        new = rewrite(args.docs, text)
        if new != text:
            atomic_write_text(path, new)
        print(f"{path}: {len(BLOCK.findall(new))} generated blocks")
    return 1 if stale_any else 0


ARTICLE = "article.md"
"""The article, beside the docs directory (``docs/article.md``)."""
MODEL = "model.md"
"""The model's statement, beside the docs directory (``docs/model.md``)."""


def documents(docs: Path) -> list[Path]:
    """The files whose generated blocks come from ``docs``: its README.md, the bench's
    README.md, the article and the model beside it (``docs/bench/``,
    ``docs/article.md``, ``docs/model.md``: its searched defaults) and, beside the docs
    directory's parent, the repository's README.md (its results section)."""
    top = Path(docs).resolve().parents[1] / README
    bench = Path(docs).parent / BENCH / README
    article = Path(docs).parent / ARTICLE
    model = Path(docs).parent / MODEL
    return [Path(docs) / README, *(p for p in (bench, article, model, top) if p.exists())]


if __name__ == "__main__":
    sys.exit(main())
