"""New skills from old (issue 21): a model trained on one handle (``right``, angle 0
around the cup) goes on training with the handle moved by ``delta`` degrees; which actor
expert ends on top for the new handle, how fast the new skill comes against a fresh
model, what the old one loses.

Definitions (fixed before the study's stage-2 results existed; the commit that added this
module is older than ``results/accommodation``):

- A **moved cell** is a two-phase sequence ``[right T1, new T2]`` (``new`` may be
  ``right``: delta 0, the control). ``w1`` is the window that ends phase 1.
- **Old ranking**: the actor gates of the old handle's test at ``w1`` (the noise-free
  grid test's first start), experts sorted from the largest. The **old top** is first,
  the **old runner-up** second.
- **New top**: the expert with the largest actor gate of the new handle's test at the end
  of training. **Recruitment class** (multi-expert models only): *assimilation* if it is
  the old top, *latent duplication* if it is the old runner-up, *accommodation* if it
  ranked third or lower for the old handle ("far from the top"). With E experts and a new
  top drawn at random the fractions would be 1/E, 1/E and the rest (:func:`chance`; 25 /
  25 / 50 % with 4).
- **Prior top of the new handle**: the largest actor gate of the new handle's test at
  ``w1``, before any training on it. ``kept prior top`` says whether the new top is it:
  whether the gate's existing ranking of the new input decided the recruitment.
- **Forgetting** ``F = p_old(w1) - p_old(end)`` (points of success).
- **Forward transfer** as Continual World defines it (Wolczyk et al. 2021):
  ``FT = (AUC - AUC_b) / (1 - AUC_b)``, ``AUC`` the area under the new handle's success
  over phase 2 divided by its length (:func:`mjx_reach.analysis.continual.phase_auc`),
  ``AUC_b`` the mean over seeds of the same area for the same model trained on the new
  handle alone from scratch for ``T2`` (the stage-1 directory's ``alone-<new>`` cells).
- **Time to 85 %**: the first time in the phase at which the new handle's success reaches
  85 %, linearly interpolated between two tests; runs that never reach it count as the
  phase's length (censored: ``reached`` says how many did).
- **Knock-out kept of the new skill**: success on the new handle with its top actor
  expert knocked out / intact success, at the end (seeds with intact success 0 left out).

Claims judged per model (:func:`verdicts`), each one that the data can refute. The
paper's: the runner-up learns the skill in background (without its top actor expert the
old handle keeps at least half its success at the switch, IQM), and new skills grow from
old ones through it (where the old runner-up is recruited, FT's CI lies above 0). The
framing's: assimilation for near moves (delta <= 30: assimilation in at least half the
seeds), accommodation for far ones (delta >= 135: accommodation in at least half), latent
duplication as a route (at some delta the old runner-up is recruited more often than
chance, its Wilson interval above 25 %). And: positive transfer for near moves (FT's CI
above 0), the old skill kept (forgetting <= 10 points, IQM, at every delta).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402
from mjx_reach.analysis.continual import forward_transfer, parse_phases, phase_auc  # noqa: E402
from mjx_reach.analysis.format import iqm_ci  # noqa: E402
from mjx_reach.analysis.plotting import iqm_errorbar  # noqa: E402
from mjx_reach.analysis.results import (  # noqa: E402
    Results,
    ResultsError,
    condition_angles,
    load_results,
)

OLD = "right"
"""The first skill's handle."""
CRITERION = 0.85
"""Success that counts as learned (the paper's 85 %)."""
ASSIMILATION, DUPLICATION, ACCOMMODATION = "assimilation", "latent duplication", "accommodation"
CLASSES = (ASSIMILATION, DUPLICATION, ACCOMMODATION)


def chance(n_experts: int) -> dict[str, float]:
    """Class fractions of a new top expert drawn at random among ``n_experts``: 1/E for
    the old top and for the old runner-up, the rest for accommodation (25 / 25 / 50 % with
    the paper's 4)."""
    one = 1.0 / n_experts
    return {ASSIMILATION: one, DUPLICATION: one, ACCOMMODATION: max(1.0 - 2 * one, 0.0)}


NEAR, FAR = 30.0, 135.0
"""Moves up to ``NEAR`` degrees are near, from ``FAR`` on far (the claims' ranges)."""
MAX_FORGETTING = 0.10


@dataclass
class Study:
    """The moved cells' results and the stage-1 results (fresh baselines); ``first`` is
    None where the stage-1 directory cannot be found (no transfer then)."""

    moved: Results
    first: Results | None


def find_first_stage(results: Results) -> Path | None:
    """The directory ``init_from`` named, as written, or relative to the results
    directory's parent's parent (``results/x`` naming ``results/y`` from the repository
    root), or beside it."""
    spec = results.manifest.get("spec", {})
    source = spec.get("init_from")
    if not source:
        return None
    here = Path(results.directory).resolve()
    for candidate in (Path(source), here.parent.parent / source, here.parent / Path(source).name):
        if (candidate / "manifest.json").exists():
            return candidate
    return None


def study_of(moved: Results, first: str | Path | None = None) -> Study:
    """``moved`` with its stage-1 results: ``first``, else the directory its ``init_from``
    names; for a sweep of whole sequences, its own fresh cells, if any. ResultsError when
    the stage-1 directory is there but cannot be read."""
    path = Path(first) if first else find_first_stage(moved)
    if path is None:
        return Study(moved, moved if _has_fresh(moved) else None)
    return Study(moved, load_results(path))


def load_study(directory: str | Path, first: str | Path | None = None) -> Study:
    """:func:`study_of` the results in ``directory``."""
    return study_of(load_results(directory), first)


def _has_fresh(results: Results) -> bool:
    d = results.done
    return bool(((d["phases"] != "") & ~d["phases"].str.contains("|", regex=False)).any())


def angular_distance(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return float(min(d, 360.0 - d))


def recruitment_class(old_ranking: list[int], new_top: int) -> str:
    """The class of the new top expert given the old handle's experts from the largest
    gate down: ``recruitment_class([2, 0, 3, 1], 0)`` is latent duplication."""
    place = list(old_ranking).index(int(new_top))
    return ASSIMILATION if place == 0 else DUPLICATION if place == 1 else ACCOMMODATION


def time_to_criterion(
    seconds: np.ndarray, success: np.ndarray, start: float, end: float, criterion=CRITERION
) -> float:
    """Seconds from ``start`` until ``success`` first reaches ``criterion`` (linear between
    tests; 0 if it already has at ``start``); NaN if it does not by ``end``."""
    t, p = np.asarray(seconds, float), np.asarray(success, float)
    inside = (t >= start - 1e-9) & (t <= end + 1e-9)
    t, p = t[inside], p[inside]
    order = np.argsort(t)
    t, p = t[order], p[order]
    hit = np.flatnonzero(p >= criterion - 1e-12)
    if hit.size == 0:
        return float("nan")
    i = int(hit[0])
    if i == 0:
        return float(t[0] - start)
    frac = (criterion - p[i - 1]) / (p[i] - p[i - 1])
    return float(t[i - 1] + frac * (t[i] - t[i - 1]) - start)


def _evals(results: Results) -> pd.DataFrame:
    ev = results.evals
    ev = ev[ev["cell_id"].isin(results.done["cell_id"])].copy()
    ev["seconds"] = ev["window"] * results.window_seconds
    return ev


def _gates(ev: pd.DataFrame, condition: str, window: int) -> np.ndarray | None:
    row = ev[(ev["condition"] == condition) & (ev["window"] == window)]
    return None if row.empty else np.asarray(row["actor_gates"].iloc[0], float)


def fresh_rows(first: Results | None) -> pd.DataFrame:
    """One row per fresh one-phase cell of the stage-1 directory: model, condition, seed,
    phase length, AUC over it, time to 85 % and final success."""
    columns = ["model", "condition", "seed", "seconds", "auc", "t85", "final"]
    if first is None:
        return pd.DataFrame(columns=columns)
    ev = _evals(first)
    rows = []
    for _, cell in first.done.iterrows():
        phases = parse_phases(cell["phases"])
        if len(phases) != 1 or len(phases[0][0]) != 1:
            continue
        ((condition,), seconds) = phases[0]
        p = ev[(ev["cell_id"] == cell["cell_id"]) & (ev["condition"] == condition)]
        p = p.sort_values("seconds")
        rows.append(
            {
                "model": cell["model"],
                "condition": condition,
                "seed": cell["seed"],
                "seconds": seconds,
                "auc": phase_auc(p["seconds"], p["success"], 0.0, seconds),
                "t85": time_to_criterion(p["seconds"], p["success"], 0.0, seconds),
                "final": float(p["success"].iloc[-1]) if len(p) else np.nan,
            }
        )
    return pd.DataFrame(rows, columns=columns)


def moved_cells(results: Results) -> pd.DataFrame:
    """The done cells that are moved cells: two-phase sequences whose first phase trains
    the old handle alone and whose second trains one handle."""

    def moved(label: str) -> bool:
        phases = parse_phases(label)
        return len(phases) == 2 and phases[0][0] == (OLD,) and len(phases[1][0]) == 1

    done = results.done
    return done[done["phases"].map(moved)]


def seed_rows(study: Study) -> pd.DataFrame:
    """One row per moved cell (model, delta, seed): the old ranking, the new top and its
    class, success on both handles, forgetting, transfer, time to 85 % and knock-outs."""
    moved = study.moved
    ev = _evals(moved)
    fresh = fresh_rows(study.first)
    knock = moved.knockouts
    if not knock.empty:
        knock = knock[knock["network"] == "actor"]
    first_knock = study.first.knockouts if study.first is not None else pd.DataFrame()
    if not first_knock.empty:
        first_knock = first_knock[first_knock["network"] == "actor"]
    first_cells = study.first.done if study.first is not None else pd.DataFrame()
    first_ev = _evals(study.first) if study.first is not None else pd.DataFrame()
    rows = []
    for _, cell in moved_cells(moved).iterrows():
        (_, t1), ((new,), t2) = parse_phases(cell["phases"])
        w1 = int(round(t1 / moved.window_seconds))
        mine = ev[ev["cell_id"] == cell["cell_id"]]
        end = int(mine["window"].max())
        source = _source_cell(first_cells, cell)
        if not (mine["window"] == w1).any() and source is not None:
            # results written before a continued run tested at its start: the test at the
            # switch is the stage-1 run's final test (the same agent)
            mine = pd.concat([first_ev[first_ev["cell_id"] == source], mine])
        old_gates, new_prior = _gates(mine, OLD, w1), _gates(mine, new, w1)
        new_gates = _gates(mine, new, end)
        if old_gates is None or new_gates is None:
            continue
        angles = condition_angles(cell)
        old_ranking = [int(i) for i in np.argsort(-old_gates, kind="stable")]
        new_top = int(np.argmax(new_gates))

        def success(condition: str, window: int, frame=mine) -> float:
            s = frame.loc[
                (frame["condition"] == condition) & (frame["window"] == window), "success"
            ]
            return float(s.iloc[0]) if len(s) else np.nan

        p = mine[mine["condition"] == new].sort_values("seconds")
        auc = phase_auc(p["seconds"], p["success"], t1, t1 + t2)
        base = fresh[
            (fresh["model"] == cell["model"])
            & (fresh["condition"] == new)
            & np.isclose(fresh["seconds"].astype(float), t2)
        ]
        baseline = float(base["auc"].mean()) if len(base) else np.nan
        row = {
            "cell_id": cell["cell_id"],
            "model": cell["model"],
            "n_experts": int(cell["n_experts"]),
            "gating": cell["gating"],
            "seed": int(cell["seed"]),
            "experiment": cell["experiment"],
            "new": new,
            "delta": angular_distance(angles[OLD], angles[new]),
            "old_ranking": " ".join(map(str, old_ranking)),
            "old_top": old_ranking[0],
            "old_runner_up": old_ranking[1] if len(old_ranking) > 1 else -1,
            "old_runner_up_gate": float(np.sort(old_gates)[-2]) if old_gates.size > 1 else 0.0,
            "prior_top": int(np.argmax(new_prior)) if new_prior is not None else -1,
            "new_top": new_top,
            "new_top_gate": float(new_gates.max()),
            "class": recruitment_class(old_ranking, new_top) if old_gates.size > 1 else "",
            "kept_prior_top": (new_top == int(np.argmax(new_prior)))
            if new_prior is not None
            else np.nan,
            "old_at_switch": success(OLD, w1),
            "old_at_end": success(OLD, end),
            "new_at_switch": success(new, w1),
            "new_at_end": success(new, end),
            "auc": auc,
            "baseline_auc": baseline,
            "forward_transfer": forward_transfer(auc, baseline),
            "t85": time_to_criterion(p["seconds"], p["success"], t1, t1 + t2),
            "phase_seconds": t2,
        }
        row["forgetting"] = row["old_at_switch"] - row["old_at_end"]
        if not knock.empty:
            k = knock[(knock["cell_id"] == cell["cell_id"]) & (knock["condition"] == new)]
            if len(k) and float(k["intact_success"].iloc[0]) > 0:
                row["new_kept"] = float(k["success"].iloc[0]) / float(k["intact_success"].iloc[0])
        if source is not None and not first_knock.empty:
            k = first_knock[(first_knock["cell_id"] == source) & (first_knock["condition"] == OLD)]
            if len(k) and float(k["intact_success"].iloc[0]) > 0:
                row["old_kept_at_switch"] = float(k["success"].iloc[0]) / float(
                    k["intact_success"].iloc[0]
                )
        rows.append(row)
    frame = pd.DataFrame(rows)
    for column in ("new_kept", "old_kept_at_switch"):
        if column not in frame:
            frame[column] = np.nan
    return frame.sort_values(["model", "delta", "seed"]).reset_index(drop=True) if rows else frame


def switch_agreement(study: Study) -> tuple[int, int]:
    """(agreeing, compared): moved cells whose test at the switch (the continued run's
    first test) equals, condition by condition, the final test of the stage-1 run it
    started from: success, touch times and gates to the last digit. A moved directory
    trained from scratch, or one without its stage 1, compares nothing."""
    if study.first is None or study.first is study.moved:
        return 0, 0
    moved_ev, first_ev = _evals(study.moved), _evals(study.first)
    columns = ["condition", "success", "n_success", "mean_time_to_touch", "actor_gates"]
    agree = compared = 0
    for _, cell in study.moved.done.iterrows():
        phases = parse_phases(cell["phases"])
        source = _source_cell(study.first.done, cell) if len(phases) == 2 else None
        if source is None:
            continue
        w1 = int(round(phases[0][1] / study.moved.window_seconds))
        a = moved_ev[(moved_ev["cell_id"] == cell["cell_id"]) & (moved_ev["window"] == w1)]
        b = first_ev[(first_ev["cell_id"] == source) & (first_ev["window"] == w1)]
        if a.empty or b.empty:
            continue
        compared += 1
        a = a[columns].sort_values("condition").reset_index(drop=True)
        b = b[columns].sort_values("condition").reset_index(drop=True)
        agree += int(_rows_differing(a, b) == 0)
    return agree, compared


def _source_cell(first_cells: pd.DataFrame, cell: pd.Series) -> str | None:
    """The stage-1 cell a moved cell started from: same model and seed, the first skill
    alone (``[right T1]``)."""
    if first_cells.empty:
        return None
    label = f"{OLD}:{parse_phases(cell['phases'])[0][1]:g}"
    match = first_cells[
        (first_cells["model"] == cell["model"])
        & (first_cells["seed"] == cell["seed"])
        & (first_cells["phases"] == label)
    ]
    return str(match["cell_id"].iloc[0]) if len(match) else None


def _proportion_text(mask) -> str:
    p = stats.proportion(mask)
    if p.n == 0:
        return "-"
    return f"{p.k}/{p.n} ({100 * p.fraction:.0f}% [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}])"


def recruitment_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per multi-expert model and delta: the seeds in each recruitment class, k/n (% [95%
    Wilson CI]), and how often the new top was the new handle's prior top."""
    multi = rows[rows["n_experts"] > 1]
    out = []
    for (model, delta), g in multi.groupby(["model", "delta"], sort=True):
        out.append(
            {
                "model": model,
                "delta (deg)": int(delta),
                **{c: _proportion_text(g["class"] == c) for c in CLASSES},
                "new top = prior top of the new handle": _proportion_text(
                    g["kept_prior_top"].dropna().astype(bool)
                ),
                "seeds": len(g),
            }
        )
    return pd.DataFrame(out)


def by_class_table(rows: pd.DataFrame) -> pd.DataFrame:
    """What goes with each recruitment class, per multi-expert model, over every move
    (delta > 0): seeds, how often the new top was the new handle's prior top, success on
    the new handle before training on it, the old skill kept without its top actor expert
    at the switch (the latent duplication the runner-up had), and the transfer; IQM [95%
    CI] over the class's seeds."""
    moves = rows[(rows["n_experts"] > 1) & (rows["delta"] > 0)]
    out = []
    for (model, c), g in moves.groupby(["model", "class"], sort=True):
        out.append(
            {
                "model": model,
                "class": c,
                "seeds (all moves)": len(g),
                "new top = prior top of the new handle": _proportion_text(
                    g["kept_prior_top"].dropna().astype(bool)
                ),
                "new before %": iqm_ci(stats.aggregate(g["new_at_switch"]), n=False),
                "old kept without its top at the switch %": iqm_ci(
                    stats.aggregate(g["old_kept_at_switch"].dropna()), n=False
                ),
                "forward transfer FT": iqm_ci(
                    stats.aggregate(g["forward_transfer"].dropna()), 1.0, n=False, digits=2
                ),
                "new at end %": iqm_ci(stats.aggregate(g["new_at_end"]), n=False),
            }
        )
    return pd.DataFrame(out)


def fractions(rows: pd.DataFrame) -> pd.DataFrame:
    """Per multi-expert model, delta and class: k, n, fraction and its Wilson interval
    (the numbers behind :func:`recruitment_table` and the figure)."""
    multi = rows[rows["n_experts"] > 1]
    out = []
    for (model, delta), g in multi.groupby(["model", "delta"], sort=True):
        for c in CLASSES:
            p = stats.proportion(g["class"] == c)
            out.append(
                {
                    "model": model,
                    "delta": float(delta),
                    "class": c,
                    "k": p.k,
                    "n": p.n,
                    "fraction": p.fraction,
                    "ci_low": p.ci_low,
                    "ci_high": p.ci_high,
                }
            )
    return pd.DataFrame(out)


def transfer_table(rows: pd.DataFrame, fresh: pd.DataFrame) -> pd.DataFrame:
    """Per model and delta, IQM [95% CI] over seeds: success on the new handle before
    training on it and at the end, forward transfer, time to 85 % against the fresh
    model's, forgetting of the old handle, and the knock-out kept of the new skill."""
    out = []
    for (model, delta), g in rows.groupby(["model", "delta"], sort=True):
        new = g["new"].iloc[0]
        t2 = float(g["phase_seconds"].iloc[0])
        f = fresh[
            (fresh["model"] == model)
            & (fresh["condition"] == new)
            & np.isclose(fresh["seconds"].astype(float), t2)
        ]
        moved_t = g["t85"].fillna(t2)
        fresh_t = f["t85"].fillna(t2) if len(f) else pd.Series(dtype=float)
        out.append(
            {
                "model": model,
                "delta (deg)": int(delta),
                "new handle": new,
                "new before %": iqm_ci(stats.aggregate(g["new_at_switch"]), n=False),
                "new at end %": iqm_ci(stats.aggregate(g["new_at_end"]), n=False),
                "fresh at end %": iqm_ci(stats.aggregate(f["final"]), n=False) if len(f) else "-",
                "forward transfer FT": iqm_ci(
                    stats.aggregate(g["forward_transfer"].dropna()), 1.0, n=False, digits=2
                ),
                "time to 85 % (s)": iqm_ci(stats.aggregate(moved_t), 1.0, n=False, digits=0),
                "fresh time to 85 % (s)": iqm_ci(stats.aggregate(fresh_t), 1.0, n=False, digits=0)
                if len(f)
                else "-",
                "reached 85 %": f"{int(g['t85'].notna().sum())}/{len(g)}",
                "fresh reached 85 %": f"{int(f['t85'].notna().sum())}/{len(f)}" if len(f) else "-",
                "P(faster than fresh)": _faster(moved_t, fresh_t),
                "forgetting F (points)": iqm_ci(stats.aggregate(g["forgetting"]), n=False),
                "new skill kept without its top actor": iqm_ci(
                    stats.aggregate(g["new_kept"].dropna()), n=False
                )
                if g["n_experts"].iloc[0] > 1
                else "-",
                "seeds": len(g),
            }
        )
    return pd.DataFrame(out)


def _faster(moved: pd.Series, fresh: pd.Series) -> str:
    """P(a moved seed reaches 85 % sooner than a fresh one), censored times included."""
    if not len(fresh):
        return "-"
    return f"{stats.probability_of_improvement(-moved, -fresh):.2f}"


def verdicts(rows: pd.DataFrame) -> pd.DataFrame:
    """The framing's claims, judged per multi-expert model: holds / fails, or untested
    where the data has nothing to judge (no move in range, no baseline, no knock-out),
    with the numbers that decide it (see the module docstring for each criterion)."""
    out = []
    for model, g in rows[rows["n_experts"] > 1].groupby("model", sort=True):
        by_chance = chance(int(g["n_experts"].iloc[0]))
        moves = g[g["delta"] > 0]
        near = moves[moves["delta"] <= NEAR]
        far = moves[moves["delta"] >= FAR]

        def share(frame, c):
            return stats.proportion(frame["class"] == c)

        def by_delta(frame, c):
            return {d: share(x, c) for d, x in frame.groupby("delta")}

        near_a, far_c = by_delta(near, ASSIMILATION), by_delta(far, ACCOMMODATION)
        dup = by_delta(moves, DUPLICATION)
        dup_route = [d for d, p in dup.items() if p.ci_low > by_chance[DUPLICATION]]
        ft_near = {
            d: stats.aggregate(x["forward_transfer"].dropna())
            for d, x in near.groupby("delta")
            if x["forward_transfer"].notna().sum() > 1
        }
        forget = {
            d: stats.iqm(x["forgetting"].dropna())
            for d, x in moves.groupby("delta")
            if x["forgetting"].notna().any()
        }

        def listing(values: dict, fmt) -> str:
            return "; ".join(f"{d:g}: {fmt(v)}" for d, v in values.items())

        def frac(p):
            return f"{p.k}/{p.n}"

        # the stage-1 agent is one per seed: its knock-out once per seed
        per_seed = g.drop_duplicates("seed")["old_kept_at_switch"].dropna()
        background = stats.aggregate(per_seed)
        dup_ft = stats.aggregate(
            moves.loc[moves["class"] == DUPLICATION, "forward_transfer"].dropna()
        )

        for key, claim, holds, evidence in (
            (
                "background",
                "the paper: the runner-up learns the skill in background (the old handle "
                "without its top actor expert keeps >= 50 % of its success at the switch, IQM)",
                None if background.n == 0 else background.iqm >= 0.5,
                f"{100 * background.iqm:.1f} [{100 * background.ci_low:.1f}, "
                f"{100 * background.ci_high:.1f}] % (n={background.n})"
                if background.n
                else "no knock-outs",
            ),
            (
                "near-assimilated",
                "near moves (delta <= 30) are assimilated: the old top wins in >= half the seeds",
                None if not near_a else all(p.fraction >= 0.5 for p in near_a.values()),
                listing(near_a, frac),
            ),
            (
                "far-accommodated",
                "far moves (delta >= 135) are accommodated: an expert ranked 3rd or lower wins in "
                ">= half the seeds",
                None if not far_c else all(p.fraction >= 0.5 for p in far_c.values()),
                listing(far_c, frac),
            ),
            (
                "duplication-route",
                "latent duplication is a route: at some delta the old runner-up wins more often "
                f"than chance (Wilson interval above {100 * by_chance[DUPLICATION]:.0f} %)",
                None if not dup else bool(dup_route),
                listing(
                    dup, lambda p: f"{p.k}/{p.n} [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}]"
                ),
            ),
            (
                "duplication-transfer",
                "the paper: new skills from old via the runner-up: where the old runner-up wins, "
                "the new skill comes faster than from scratch (FT's 95% CI above 0, the seeds "
                "of every move pooled)",
                None if dup_ft.n < 2 else dup_ft.ci_low > 0,
                f"{dup_ft.iqm:.2f} [{dup_ft.ci_low:.2f}, {dup_ft.ci_high:.2f}] (n={dup_ft.n})"
                if dup_ft.n
                else "no seed with both a runner-up win and a baseline",
            ),
            (
                "near-transfer",
                "near moves transfer forward: FT's 95% CI above 0",
                None if not ft_near else all(a.ci_low > 0 for a in ft_near.values()),
                listing(ft_near, lambda a: f"{a.iqm:.2f} [{a.ci_low:.2f}, {a.ci_high:.2f}]"),
            ),
            (
                "old-kept",
                "the old skill survives every move: forgetting <= 10 points (IQM)",
                None if not forget else all(v <= MAX_FORGETTING for v in forget.values()),
                listing(forget, lambda v: f"{100 * v:.1f}"),
            ),
        ):
            out.append(
                {
                    "model": model,
                    "id": key,
                    "claim": claim,
                    "verdict": "untested" if holds is None else "holds" if holds else "fails",
                    "evidence (per delta)": evidence,
                }
            )
    return pd.DataFrame(out)


COLOURS = {ASSIMILATION: "#4477aa", DUPLICATION: "#ee6677", ACCOMMODATION: "#228833"}


def recruitment_figure(rows: pd.DataFrame):
    """Stacked fractions of seeds per recruitment class against delta, one panel per
    multi-expert model."""
    frac = fractions(rows)
    if frac.empty:
        return None
    models = list(dict.fromkeys(frac["model"]))
    fig, axes = plt.subplots(
        1, len(models), figsize=(3.2 * len(models), 3.2), sharey=True, squeeze=False
    )
    for ax, model in zip(axes[0], models, strict=True):
        sub = frac[frac["model"] == model]
        deltas = sorted(sub["delta"].unique())
        x = np.arange(len(deltas))
        bottom = np.zeros(len(deltas))
        for c in CLASSES:
            y = np.array(
                [sub[(sub["delta"] == d) & (sub["class"] == c)]["fraction"].iloc[0] for d in deltas]
            )
            ax.bar(x, y, bottom=bottom, color=COLOURS[c], label=c, width=0.8)
            bottom += y
        ax.set_xticks(x, [f"{d:g}" for d in deltas])
        ax.set_title(model, fontsize=9)
        ax.set_xlabel("delta (degrees)")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("fraction of seeds")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Which actor expert ends on top for the moved handle", fontsize=10)
    fig.tight_layout()
    return fig


def transfer_figure(rows: pd.DataFrame):
    """Forward transfer (left) and forgetting of the old handle (right) against delta, one
    line per model: IQM with its 95% CI."""
    if rows.empty:
        return None
    fig, (ax_ft, ax_f) = plt.subplots(1, 2, figsize=(9, 3.4))
    models = list(dict.fromkeys(rows.sort_values("model")["model"]))
    for i, model in enumerate(models):
        g = rows[rows["model"] == model]
        deltas = sorted(g["delta"].unique())
        offset = (i - (len(models) - 1) / 2) * 1.5  # keep the error bars apart
        iqm_errorbar(
            ax_ft,
            np.array(deltas) + offset,
            [g[g["delta"] == d]["forward_transfer"].dropna() for d in deltas],
            scale=1.0,
            label=model,
        )
        iqm_errorbar(
            ax_f,
            np.array(deltas) + offset,
            [g[g["delta"] == d]["forgetting"] for d in deltas],
            label=model,
        )
    ax_ft.axhline(0, color="grey", lw=0.8)
    ax_ft.set_xlabel("delta (degrees)")
    ax_ft.set_ylabel("forward transfer FT")
    ax_ft.set_title("New handle against a fresh model", fontsize=9)
    ax_f.axhline(0, color="grey", lw=0.8)
    ax_f.set_xlabel("delta (degrees)")
    ax_f.set_ylabel("forgetting of the old handle (points)")
    ax_f.set_title("Old handle: success lost in phase 2", fontsize=9)
    ax_ft.legend(fontsize=7)
    fig.tight_layout()
    return fig


def same_runs(a: str | Path, b: str | Path) -> pd.DataFrame:
    """Every cell that two results directories both ran (same experiment, model and seed,
    matched by the cells' configuration columns): whether each saved array and each test
    agree to the last digit. A row per pair: arrays compared, arrays that differ, test
    rows compared, test rows that differ (from the later directory's first test on)."""
    ra, rb = load_results(a), load_results(b)
    keys = ["experiment", "model", "seed"]
    pairs = ra.done[["cell_id", *keys]].merge(rb.done[["cell_id", *keys]], on=keys)
    if pairs.empty:
        raise ResultsError(f"{a} and {b}: no cell in common")
    out = []
    for _, p in pairs.iterrows():
        with np.load(Path(a) / "agents" / f"{p['cell_id_x']}.npz") as fa:
            with np.load(Path(b) / "agents" / f"{p['cell_id_y']}.npz") as fb:
                names = [n for n in fa.files if n != "meta"]
                differ = [n for n in names if not np.array_equal(fa[n], fb[n])]
        ea = ra.evals[ra.evals["cell_id"] == p["cell_id_x"]].drop(columns="cell_id")
        eb = rb.evals[rb.evals["cell_id"] == p["cell_id_y"]].drop(columns="cell_id")
        start = max(ea["window"].min(), eb["window"].min())
        ea = ea[ea["window"] >= start].sort_values(["window", "condition"]).reset_index(drop=True)
        eb = eb[eb["window"] >= start].sort_values(["window", "condition"]).reset_index(drop=True)
        out.append(
            {
                **{k: p[k] for k in keys},
                "arrays": len(names),
                "arrays differing": len(differ),
                "test rows": len(ea),
                "test rows differing": _rows_differing(ea, eb),
            }
        )
    return pd.DataFrame(out)


def _rows_differing(a: pd.DataFrame, b: pd.DataFrame) -> int:
    """Test rows of ``a`` and ``b`` (in the same order) that differ in any column; every
    row counts when their numbers of rows differ. NaN equals NaN; gates compare whole."""
    if len(a) != len(b) or list(a.columns) != list(b.columns):
        return max(len(a), len(b))
    same = np.ones(len(a), bool)
    for column in a.columns:
        for i, (x, y) in enumerate(zip(a[column], b[column], strict=True)):
            if isinstance(x, str) or isinstance(y, str):
                same[i] &= x == y
            else:
                same[i] &= np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
    return int((~same).sum())


def main(argv: list[str] | None = None) -> int:
    """``python -m mjx_reach.analysis.accommodation same-runs A B``: print the comparison
    of every run two directories share; exit 1 if any differs."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m mjx_reach.analysis.accommodation")
    sub = parser.add_subparsers(dest="command", required=True)
    same = sub.add_parser("same-runs", help="compare the runs two results directories share")
    same.add_argument("a")
    same.add_argument("b")
    same.add_argument("--csv", help="also write the comparison here")
    args = parser.parse_args(argv)
    try:
        table = same_runs(args.a, args.b)
    except ResultsError as err:
        print(f"error: {err}", file=__import__("sys").stderr)
        return 2
    print(table.to_string(index=False))
    if args.csv:
        from mjx_reach.core.atomic import atomic_write_bytes

        atomic_write_bytes(Path(args.csv), table.to_csv(index=False).encode())
    differing = int(
        (table["arrays differing"] > 0).sum() + (table["test rows differing"] > 0).sum()
    )
    print(f"{len(table)} runs compared; {differing} differ")
    return 1 if differing else 0


if __name__ == "__main__":
    raise SystemExit(main())
