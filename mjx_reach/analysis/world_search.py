"""Is there a world in which the paper's Table 1 holds? The world search (issue 29), seed
by seed. Data only, no JAX.

A *world* is one variant of a search sweep (``sweeps/world_search*.toml``): the handle's
distance from the cup, the cup's position, and the angles of the pair of handles ``h_a``,
``h_b`` (and ``h_c``, the third of the three-handle result) around the cup, which the
variant gives the sweep's own conditions. It is read back from each cell's row of
cells.parquet (``handle_distance``, ``cup_x``, ``cup_y`` and ``world.extra_conditions``), so
the analysis needs nothing but the committed tables.

The objective, fixed before the search ran: the fraction of seeds in which *one seed*
gives the paper's whole two-handle pattern (Table 1: 82.81 / 14.06 for 1 expert, both
handles for 4), under the paper's rule (eq. 10, rank b = 6, the default reading):

- the 1-expert half: one handle >= 75 % and the other <= 25 % (:data:`PAPER_LEARNED`,
  :data:`PAPER_FAILED`);
- the 4-expert half: both handles >= 85 % (:data:`SUCCESS`) with the handles' top actor
  experts apart;

the 1E and the 4E replicate of the same seed and world. Every k of n comes with its 95%
Wilson interval (:func:`mjx_reach.analysis.stats.proportion`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402
from mjx_reach.analysis.format import k_of_n  # noqa: E402, F401 (ws.k_of_n, the tables' form)
from mjx_reach.analysis.paper import PAPER_FAILED, PAPER_LEARNED, SUCCESS_MULTI  # noqa: E402
from mjx_reach.analysis.results import Results, cell_geometry, condition_angles  # noqa: E402

PAIR = ("h_a", "h_b")
"""The search's pair of handles (its own conditions)."""
THIRD = "h_c"
"""The third handle of the three-handle result."""
SUCCESS = SUCCESS_MULTI
"""A handle learned by the 4-expert model (the worlds study's rule)."""
MOST = 0.5
"""'Most seeds': more than half."""


class SearchError(ValueError):
    """A results directory that is not a world search (one line, naming it)."""


def pair_shape(a: float, b: float) -> tuple[float, float]:
    """(separation, rotation) of a pair of handle angles (degrees): the smaller arc
    between them and the direction of its bisector, in [0, 360)."""
    d = (b - a) % 360.0
    if d > 180.0:
        a, d = b, 360.0 - d
    return float(d), float((a + d / 2.0) % 360.0)


SHAPE_COLUMNS = (
    "world",
    "handle_distance",
    "cup_x",
    "cup_y",
    *(f"angle_{c}" for c in (*PAIR, THIRD)),
    "separation",
    "rotation",
    "gaze_inside_min",
)
"""A world's shape: the columns of :func:`worlds`."""


def worlds(results: Results) -> pd.DataFrame:
    """One row per world (variant): geometry, the handles' angles, the pair's separation
    and rotation, and how far inside the eye map's window each trained handle is seen
    (grid spacings; the sweep refuses a world under
    :data:`mjx_reach.world.geometry.GAZE_INSIDE_SPACINGS`)."""
    from mjx_reach.world.geometry import Arm

    arm = Arm.from_mjcf()
    rows = []
    for variant, cell in (
        results.done.groupby("variant", sort=False).head(1).set_index("variant").iterrows()
    ):
        angles = condition_angles(cell)
        geometry = cell_geometry(cell)
        separation, rotation = pair_shape(angles[PAIR[0]], angles[PAIR[1]])
        own = [c for c in (*PAIR, THIRD) if c in angles]
        inside = arm.gaze_inside(geometry, [angles[c] for c in own])
        rows.append(
            {
                "world": variant,
                "handle_distance": geometry.handle_distance,
                "cup_x": geometry.cup_x,
                "cup_y": geometry.cup_y,
                **{f"angle_{c}": angles[c] for c in own},
                "separation": separation,
                "rotation": rotation,
                "gaze_inside_min": float(np.min(inside)),
            }
        )
    return pd.DataFrame(rows)


def seed_rows(results: Results) -> pd.DataFrame:
    """One row per (world, seed) of the two-handle experiment (:func:`seeds_of`)."""
    ev = results.final_eval()
    if ev.empty or not (ev["conditions"] == "+".join(PAIR)).any():
        raise SearchError(
            f"{results.directory}: no finished cells of the experiment {'+'.join(PAIR)}; "
            "a world search trains its own conditions h_a and h_b (sweeps/world_search.toml)"
        )
    return seeds_of(ev)


def seeds_of(ev: pd.DataFrame) -> pd.DataFrame:
    """One row per (world, seed) of the two-handle experiment of final tests ``ev``
    (columns variant, seed, n_experts, conditions, condition, success, actor_expert): the
    1E and 4E success of each handle, whether the 4E's top actor experts differ, and the
    halves and the whole of the paper's pattern."""
    ev = ev[ev["conditions"] == "+".join(PAIR)]
    rows = []
    for (world, seed), g in ev.groupby(["variant", "seed"], sort=False):
        row: dict = {"world": world, "seed": int(seed)}
        for n, label in ((1, "1E"), (4, "4E")):
            m = g[g["n_experts"] == n].set_index("condition")
            for c in PAIR:
                row[f"{label}_{c}"] = float(m.loc[c, "success"]) if c in m.index else np.nan
            if n > 1 and set(PAIR) <= set(m.index):
                row["4E_actors_apart"] = bool(
                    m.loc[PAIR[0], "actor_expert"] != m.loc[PAIR[1], "actor_expert"]
                )
        rows.append(row)
    seeds = pd.DataFrame(rows)
    for column in [*(f"{m}_{c}" for m in ("1E", "4E") for c in PAIR), "4E_actors_apart"]:
        if column not in seeds:
            seeds[column] = np.nan
    one = seeds[[f"1E_{c}" for c in PAIR]].to_numpy(np.float64)
    four = seeds[[f"4E_{c}" for c in PAIR]].to_numpy(np.float64)
    seeds["one_expert_pattern"] = (one.max(1) >= PAPER_LEARNED) & (one.min(1) <= PAPER_FAILED)
    seeds["one_expert_lenient"] = one.min(1) <= 0.5
    seeds["four_expert_both"] = four.min(1) >= SUCCESS
    seeds["four_expert_half"] = seeds["four_expert_both"] & (seeds["4E_actors_apart"] == True)  # noqa: E712 (NaN: not run)
    seeds["whole_pattern"] = seeds["one_expert_pattern"] & seeds["four_expert_half"]
    seeds["4E_ran"] = ~np.isnan(four).any(axis=1)
    return seeds


def three_rows(results: Results) -> pd.DataFrame:
    """One row per (world, seed) of the three-handle experiment: the 4E's success of each
    handle, whether all three reach :data:`SUCCESS`, and whether their top actor experts
    all differ."""
    ev = results.final_eval()
    handles = (*PAIR, THIRD)
    ev = ev[(ev["conditions"] == "+".join(handles)) & (ev["n_experts"] > 1)]
    rows = []
    for (world, seed), g in ev.groupby(["variant", "seed"], sort=False):
        m = g.set_index("condition")
        rows.append(
            {
                "world": world,
                "seed": int(seed),
                **{f"4E_{c}": float(m.loc[c, "success"]) for c in handles},
                "three_all": bool((m["success"] >= SUCCESS).all()),
                "three_apart": bool(m["actor_expert"].nunique() == len(handles)),
            }
        )
    return pd.DataFrame(rows)


HALVES = {
    "one_expert_pattern": "1E: one >= 75 %, other <= 25 %",
    "four_expert_half": "4E: both >= 85 %, actors apart",
    "whole_pattern": "whole pattern, one seed",
}


def world_table(seeds: pd.DataFrame, shapes: pd.DataFrame, three=None) -> pd.DataFrame:
    """Per world: k of n seeds and its Wilson interval for each half and the whole of the
    pattern (and, with ``three``, the three-handle result), beside the world's shape.

    Where the 4E half was not run (the coarse grid's pruning: the 4E model ran only where
    the 1E half appeared in some seed), its counts are NaN, and the whole pattern is 0 of
    n, which the 1E half's 0 of n implies. The 4E columns count the seeds whose 4E model
    ran (``COLUMN_n`` holds each column's n)."""
    rows = []
    for world, g in seeds.groupby("world", sort=False):
        row = {"world": world}
        ran = g["4E_ran"] if "4E_ran" in g else pd.Series(True, index=g.index)
        for column in [*HALVES, "one_expert_lenient", "four_expert_both"]:
            four = column.startswith("four") or column == "whole_pattern"
            rows_of = g[ran] if four else g
            if column == "whole_pattern" and not g["one_expert_pattern"].any():
                rows_of = g  # no 1E half in any seed: no whole pattern, 4E run or not
            if not len(rows_of):
                row.update({column: np.nan, f"{column}_low": np.nan, f"{column}_high": np.nan})
                row[f"{column}_n"] = 0
                continue
            p = stats.proportion(rows_of[column])
            row.update({column: p.k, f"{column}_low": p.ci_low, f"{column}_high": p.ci_high})
            row[f"{column}_n"] = p.n
        row["seeds"] = len(g)
        row["4E_seeds"] = int(ran.sum())
        if three is not None and not three.empty:
            t = three[three["world"] == world]
            p = stats.proportion(t["three_all"])
            row.update(
                {
                    "three_all": p.k,
                    "three_all_low": p.ci_low,
                    "three_all_high": p.ci_high,
                    "three_seeds": len(t),
                }
            )
        rows.append(row)
    table = pd.DataFrame(rows)
    return shapes.merge(table, on="world")


def ranked(table: pd.DataFrame) -> pd.DataFrame:
    """Worlds best first: the whole pattern's fraction, then its Wilson lower end, then the
    1-expert half (the half that no distance moved)."""
    t = table.assign(_f=table["whole_pattern"] / table["whole_pattern_n"])
    return t.sort_values(
        ["_f", "whole_pattern_low", "one_expert_pattern"], ascending=False, kind="stable"
    ).drop(columns="_f")


def display_table(table: pd.DataFrame) -> pd.DataFrame:
    """The world table as the report prints it: k/n (%, Wilson CI) per half."""
    out = table[["world", "handle_distance", "separation", "rotation", "gaze_inside_min"]].copy()
    out["handle_distance"] = (100 * out["handle_distance"]).round(1)
    out = out.rename(columns={"handle_distance": "d (cm)", "gaze_inside_min": "eye map margin"})
    out["eye map margin"] = out["eye map margin"].round(1)
    for column, label in HALVES.items():
        out[label] = [
            "not run" if k != k else k_of_n(int(k), int(n))
            for k, n in zip(table[column], table[f"{column}_n"], strict=True)
        ]
    if "three_all" in table:
        out["4E three >= 85 %"] = [
            k_of_n(int(k), int(n)) if n == n and n > 0 else "not run"
            for k, n in zip(table["three_all"].fillna(0), table["three_seeds"], strict=True)
        ]
    return out


def map_figure(table: pd.DataFrame):
    """The objective over the space: rows = the 1E half, the 4E half and the whole
    pattern; columns = handle distances; x = the pair's rotation, one line per separation,
    the band its 95% Wilson interval over seeds (a count of seeds, not an IQM)."""
    distances = sorted(table["handle_distance"].unique())
    fig, axes = plt.subplots(
        len(HALVES),
        len(distances),
        figsize=(4.2 * len(distances), 2.6 * len(HALVES)),
        squeeze=False,
        sharey=True,
    )
    colours = plt.get_cmap("viridis")
    separations = sorted(table["separation"].unique())
    default_cup = (table["cup_x"] == 0.04) & (table["cup_y"] == 0.25)
    for j, d in enumerate(distances):
        sub = table[(table["handle_distance"] == d) & default_cup]
        moved = table[(table["handle_distance"] == d) & ~default_cup]
        for i, (column, label) in enumerate(HALVES.items()):
            ax = axes[i, j]
            for k, sep in enumerate(separations):
                s = sub[sub["separation"] == sep].sort_values("rotation")
                if s.empty:
                    continue
                colour = colours(k / max(1, len(separations) - 1))
                frac = s[column] / s[f"{column}_n"]
                ax.plot(s["rotation"], 100 * frac, "o-", color=colour, label=f"s = {sep:g} deg")
                ax.fill_between(
                    s["rotation"],
                    100 * s[f"{column}_low"],
                    100 * s[f"{column}_high"],
                    color=colour,
                    alpha=0.15,
                )
            if len(moved):
                ax.plot(
                    moved["rotation"],
                    100 * moved[column] / moved[f"{column}_n"],
                    "kx",
                    label="cup moved (refinement)",
                )
            ax.axhline(100 * MOST, color="grey", linestyle=":", linewidth=0.8)
            ax.set_ylim(-2, 102)
            ax.set_xticks(sorted(sub["rotation"].unique()))
            ax.tick_params(labelsize=7)
            if i == 0:
                ax.set_title(f"handle {100 * d:g} cm from the cup", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{label}\n% of seeds", fontsize=8)
            if i == len(HALVES) - 1:
                ax.set_xlabel("rotation of the pair (deg; 270 faces the robot)", fontsize=8)
    for ax in axes[0]:
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(
        "World search: % of the search seeds (a count of seeds, 95% Wilson band; cup at "
        "(4, 25) cm unless marked); dotted: most seeds",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------ the mechanism
def arc_angles(a: float, b: float, n: int = 9) -> list[float]:
    """``n`` angles from ``a`` to ``b`` (degrees) along the smaller arc, both ends in."""
    separation, rotation = pair_shape(a, b)
    start = (rotation - separation / 2.0) % 360.0
    return [float((start + separation * t) % 360.0) for t in np.linspace(0.0, 1.0, n)]


def mechanism_rows(results_dir, world: str, grid: int = 11) -> tuple[pd.DataFrame, pd.DataFrame]:
    """What the single expert does in ``world`` (its 1E two-handle agents, re-run).

    Returns ``(fields, arc)``:

    - ``fields``, one row per (seed, shown handle): the actor's equilibrium points over a
      ``grid`` x ``grid`` lattice of postures (:func:`mjx_reach.trained.watch.policy_field`)
      taken to the hand positions they command (the arm's planar kinematics), and the
      median distance of those positions from each handle of the pair. Where the expert
      ignores which handle is shown, both shown handles command the same place.
    - ``arc``: the noise-free grid test (:func:`mjx_reach.trained.retest.retest`) at nine
      handles along the smaller arc from h_a to h_b, per seed.
    """
    from mjx_reach.trained.agents import load_agents
    from mjx_reach.trained.retest import retest
    from mjx_reach.trained.watch import policy_field
    from mjx_reach.world.geometry import Arm, handle_positions

    arm = Arm.from_mjcf()
    agents = load_agents(results_dir, variant=world, n_experts=1, experiment="+".join(PAIR))
    upper, fore = arm.link_lengths
    rows = []
    for agent in agents:
        cell = agent.cell
        handles = handle_positions(cell.geometry, [cell.condition_angles[c] for c in PAIR])
        _, eps, _, names = policy_field(agent, list(PAIR), grid)
        for shown, ep in zip(names, eps, strict=True):
            q = ep.reshape(-1, 2).astype(np.float64)
            hand = (
                np.stack(
                    [
                        upper * np.cos(q[:, 0]) + fore * np.cos(q.sum(1)),
                        upper * np.sin(q[:, 0]) + fore * np.sin(q.sum(1)),
                    ],
                    -1,
                )
                + arm.shoulder_pos[:2]
            )
            rows.append(
                {
                    "world": world,
                    "seed": cell.seed,
                    "shown": shown,
                    **{
                        f"to_{c}_cm": float(100 * np.median(np.linalg.norm(hand - h, axis=1)))
                        for c, h in zip(PAIR, handles, strict=True)
                    },
                    "commanded_x_cm": float(100 * np.median(hand[:, 0])),
                    "commanded_y_cm": float(100 * np.median(hand[:, 1])),
                }
            )
    first = agents[0].cell.condition_angles
    angles = arc_angles(first[PAIR[0]], first[PAIR[1]])
    arc = retest(
        results_dir,
        conditions=[f"a{a:g}" for a in angles],
        knockouts=["none"],
        variant=world,
        n_experts=1,
        experiment="+".join(PAIR),
    )
    arc = arc.assign(world=world)[["world", "seed", "condition", "angle", "success"]]
    return pd.DataFrame(rows), arc


def mechanism_summary(fields: pd.DataFrame, seeds: pd.DataFrame) -> pd.DataFrame:
    """Per seed of the mechanism's world: which handle the single expert learned (the
    higher success), where each shown handle makes it reach, and whether the failed
    handle's field sends the hand nearer the learned handle than the failed one."""
    rows = []
    for seed, g in fields.groupby("seed"):
        s = seeds[(seeds["world"] == g["world"].iloc[0]) & (seeds["seed"] == seed)].iloc[0]
        success = {c: s[f"1E_{c}"] for c in PAIR}
        learned = max(PAIR, key=lambda c: success[c])
        failed = PAIR[1 - PAIR.index(learned)]
        shown_failed = g[g["shown"] == failed].iloc[0]
        shown_learned = g[g["shown"] == learned].iloc[0]
        rows.append(
            {
                "seed": int(seed),
                "pattern": bool(s["one_expert_pattern"]),
                "learned": learned,
                "success_learned": success[learned],
                "success_failed": success[failed],
                "failed_shown_to_learned_cm": shown_failed[f"to_{learned}_cm"],
                "failed_shown_to_failed_cm": shown_failed[f"to_{failed}_cm"],
                "learned_shown_to_learned_cm": shown_learned[f"to_{learned}_cm"],
                "fields_apart_cm": float(
                    np.hypot(
                        shown_failed["commanded_x_cm"] - shown_learned["commanded_x_cm"],
                        shown_failed["commanded_y_cm"] - shown_learned["commanded_y_cm"],
                    )
                ),
            }
        )
    out = pd.DataFrame(rows)
    out["failed_goes_to_learned"] = (
        out["failed_shown_to_learned_cm"] < out["failed_shown_to_failed_cm"]
    )
    return out


# ------------------------------------------------------------------ Table 1 in a named world
AS_THE_PAPERS = {"h_a": "left", "h_b": "right", "h_c": "centre"}
"""Which of the paper's conditions each handle of ``paper_like`` stands for: the 1-expert
model learns h_a and fails h_b, as the paper's learned left and failed right."""
EXPERIMENT_OF = {1: "one", 2: "two", 3: "three"}


def table1_there(directories) -> pd.DataFrame:
    """The paper's Table 1 beside ours in a searched world: per experiment (by its number
    of handles) and handle, the paper's 1E and 4E success and ours, IQM [95% CI] over
    seeds (rank gating), the handles named as the paper's (:data:`AS_THE_PAPERS`)."""
    from mjx_reach.analysis.format import iqm_ci
    from mjx_reach.analysis.paper import TABLE1

    ev = pd.concat([r.final_eval() for r in _load_all(directories)], ignore_index=True)
    rows = []
    for (conditions, condition), g in ev.groupby(["conditions", "condition"], sort=False):
        experiment = EXPERIMENT_OF[len(conditions.split("+"))]
        paper = TABLE1.get((experiment, AS_THE_PAPERS.get(condition, "")), {})
        row = {
            "experiment": experiment,
            "handle": f"{condition} (as the paper's {AS_THE_PAPERS.get(condition, '?')})",
        }
        for n in (1, 4):
            values = g[g["n_experts"] == n]["success"]
            row[f"paper {n}E"] = "-" if paper.get(n) is None else f"{paper[n]:.2f}"
            row[f"ours {n}E"] = iqm_ci(stats.aggregate(values)) if len(values) else "-"
        rows.append(row)
    order = {"one": 0, "two": 1, "three": 2}
    return pd.DataFrame(rows).sort_values("experiment", key=lambda c: c.map(order), kind="stable")


# ------------------------------------------------------------------ the report
def _load_all(directories) -> list[Results]:
    from mjx_reach.analysis.results import load_results

    return [load_results(d) for d in directories]


def _two_and_shapes(directories) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The per-seed rows and the worlds' shapes of result directories taken together: a
    world's 1E and 4E cells may come from different directories (the 4E half of the
    coarse grid ran in its own sweep), so their final tests are pooled before seeds are
    matched; a cell in two directories is kept once where both agree, an error where
    they do not."""
    loaded = _load_all(directories)
    for results in loaded:
        seed_rows(results)  # the SearchError of a directory that is no search
    ev = pd.concat([r.final_eval() for r in loaded], ignore_index=True)
    # the same cell (one configuration, so one cell id) in two directories: kept once
    # where both ran it to the same result, an error where they differ
    key = ["cell_id", "condition"]
    ev = ev.drop_duplicates([*key, "success", "actor_expert"])
    twice = ev.duplicated(key)
    if twice.any():
        row = ev[twice].iloc[0]
        raise SearchError(
            f"world {row['variant']!r}, seed {row['seed']}, {row['n_experts']}E: two "
            f"directories of {[str(d) for d in directories]} disagree on cell {row['cell_id']}"
        )
    seeds = seeds_of(ev)
    shapes = pd.concat([worlds(r) for r in loaded], ignore_index=True).drop_duplicates("world")
    return seeds, shapes


def _three(directories) -> pd.DataFrame:
    loaded = _load_all(directories)
    return (
        pd.concat([three_rows(r) for r in loaded], ignore_index=True) if loaded else pd.DataFrame()
    )


def what_ran(directories) -> pd.DataFrame:
    """One row per results directory: its sweep, status, cells done of planned, the code it
    ran (commits, dirty or not), and its start, end and wall time (minutes)."""
    rows = []
    for results in _load_all(directories):
        m = results.manifest
        history = m.get("code_history", [])
        commits = sorted(
            {
                f"{h['code']['commit'][:7]}{' (dirty)' if h['code'].get('dirty') else ''}"
                for h in history
                if h.get("code", {}).get("commit")
            }
        )
        start, end = m.get("started_at"), m.get("ended_at")
        progress = Path(results.directory) / "progress.json"
        if not end and progress.exists():  # a stopped sweep: its last progress record
            import json

            stamp = json.loads(progress.read_text()).get("updated_at")
            end = pd.Timestamp(stamp, unit="s").strftime("%Y-%m-%dT%H:%M:%SZ") if stamp else None
        wall = (
            (pd.Timestamp(end) - pd.Timestamp(start)).total_seconds() / 60
            if start and end
            else np.nan
        )
        rows.append(
            {
                "directory": Path(results.directory).name,
                "sweep": m.get("spec", {}).get("name", ""),
                "status": m.get("status", ""),
                "cells done": f"{len(results.done)}/{len(results.cells)}",
                "code": ", ".join(commits),
                "started": start,
                "ended": end or "",
                "wall (min)": round(wall, 1) if wall == wall else "",
            }
        )
    return pd.DataFrame(rows)


def verdict_lines(table: pd.DataFrame, label: str) -> list[str]:
    """The headline of a world table: the best world's whole pattern, each half's best,
    and whether the halves overlap in most seeds anywhere."""
    best = ranked(table).iloc[0]
    n = int(best["seeds"])
    four = best["four_expert_half"]
    lines = [
        f"- {label}: the best world is `{best['world']}` (separation {best['separation']:g} deg, "
        f"rotation {best['rotation']:g} deg, handle {100 * best['handle_distance']:g} cm): the "
        f"whole pattern in {k_of_n(int(best['whole_pattern']), int(best['whole_pattern_n']))}"
        f" seeds; 1E half {k_of_n(int(best['one_expert_pattern']), n)}, 4E half "
        + ("not run" if four != four else k_of_n(int(four), int(best["four_expert_half_n"])))
        + "."
    ]
    for column, words in HALVES.items():
        if table[column].isna().all():
            lines.append(f"- {words}: not run.")
            continue
        top = table.loc[(table[column] / table[f"{column}_n"]).idxmax()]
        lines.append(
            f"- {words}: at most {k_of_n(int(top[column]), int(top[f'{column}_n']))} seeds "
            f"(`{top['world']}`)."
        )
    most = {c: set(table.loc[table[c] / table[f"{c}_n"] > MOST, "world"]) for c in HALVES}
    both = most["one_expert_pattern"] & most["four_expert_half"]
    papers = table[(table["separation"] == 180.0) & (table["rotation"] == 270.0)]
    if len(papers):
        k, n = int(papers["whole_pattern"].sum()), int(papers["whole_pattern_n"].sum())
        lines.append(
            f"- In the worlds whose pair is the paper's (left and right of the cup: separation "
            f"180, rotation 270; {', '.join(f'`{w}`' for w in papers['world'])}): the whole "
            f"pattern in {k_of_n(k, n)} seeds, the 1E half in "
            f"{k_of_n(int(papers['one_expert_pattern'].sum()), int(papers['seeds'].sum()))}."
        )
    ran = int(table["four_expert_half"].notna().sum())
    lines.append(
        f"- Worlds where the 1E half holds in most seeds: {len(most['one_expert_pattern'])} of "
        f"{len(table)}; the 4E half: {len(most['four_expert_half'])} of "
        + (f"{ran}; " if ran == len(table) else f"the {ran} where it ran; ")
        + f"both: {len(both)}"
        + (f" ({', '.join(sorted(both))})" if both else "")
        + f"; the whole pattern in most seeds: {len(most['whole_pattern'])}."
    )
    if "three_all" in table and table["three_all"].notna().any():
        three = table[table["three_all"].notna()]
        share = three["three_all"] / three["three_seeds"]
        top = three.loc[share.idxmax()]
        lines.append(
            f"- Three handles, 4E: all three >= 85 % in at most "
            f"{k_of_n(int(top['three_all']), int(top['three_seeds']))} seeds "
            f"(`{top['world']}`); in most seeds in {int((share > MOST).sum())} of the "
            f"{len(three)} worlds where it ran."
        )
    return lines


def build(
    search: list,
    out,
    three: list = (),
    confirm: list = (),
    confirm_three: list = (),
    mechanism: str | None = None,
    mechanism_dir=None,
    export: bool = True,
    table1: list = (),
) -> Path:
    """Write the world search's report under ``out``: the search's per-seed rows and world
    table (``search`` result directories: the coarse grid and its refinement; ``three``: the
    three-handle runs of the same worlds), the map, the confirmation (``confirm``,
    ``confirm_three``: fresh seeds) reported apart, and, with ``mechanism`` (a world) and
    ``mechanism_dir`` (the directory that saved its 1E agents), the single expert's fields
    and arc test. With ``export``, the per-seed data of every input directory is copied to
    ``out/data/NAME/`` (:func:`mjx_reach.sweep.store.export_results`: manifest, cells and
    tests, no curves or agents), from which this function reruns everything but the
    mechanism. Returns the report's path."""
    from mjx_reach.analysis.format import markdown_table
    from mjx_reach.core.atomic import atomic_write_bytes, atomic_write_text
    from mjx_reach.sweep.store import export_results

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if export:
        for directory in [*search, *three, *confirm, *confirm_three, *table1]:
            target = out / "data" / Path(directory).name
            if Path(directory).resolve() != target.resolve():
                export_results(Path(directory), target)

    def csv(frame: pd.DataFrame, name: str) -> None:
        atomic_write_bytes(out / name, frame.to_csv(index=False).encode())

    def stage(two_dirs, three_dirs, name: str) -> tuple[pd.DataFrame, pd.DataFrame]:
        """The per-seed rows and ranked world table of one stage, written as CSVs."""
        seeds, shapes = _two_and_shapes(two_dirs)
        three_seeds = _three(three_dirs)
        table = ranked(world_table(seeds, shapes, three_seeds))
        csv(seeds, f"{name}_seeds.csv")
        if not three_seeds.empty:
            csv(three_seeds, f"{name}_three_seeds.csv")
        csv(table, f"{name}_worlds.csv")
        return seeds, table

    seeds, table = stage(search, three, "search")
    shapes = table[[c for c in SHAPE_COLUMNS if c in table]]
    fig = map_figure(table)
    for ext in ("png", "pdf"):
        fig.savefig(out / f"world_search_map.{ext}", dpi=130)
    plt.close(fig)

    lines = [
        "# World search (issue 29)",
        "",
        "Is there a world in which the paper's Table 1 holds? The objective, fixed before the "
        "search ran: the fraction of seeds in which one seed gives the paper's whole two-handle "
        "pattern, eq. 10, rank b = 6, the default reading: the 1-expert model learns one handle "
        f"(>= {100 * PAPER_LEARNED:.0f} %) and not the other (<= {100 * PAPER_FAILED:.0f} %), "
        f"and the 4-expert model of the same seed reaches {100 * SUCCESS:.0f} % on both with "
        "its handles' top actor experts apart. Every k/n with its 95% Wilson interval; the map "
        "counts seeds (no IQM).",
        "",
        "## What ran",
        "",
        markdown_table(what_ran([*search, *three, *confirm, *confirm_three, *table1])),
        "",
        "## The search",
        "",
        f"{len(table)} worlds, {int(table['seeds'].max())} search seeds each "
        f"({seeds['seed'].min()}-{seeds['seed'].max()}).",
        "",
        *verdict_lines(table, "Search"),
        "",
        markdown_table(display_table(table)),
        "",
        "![map](world_search_map.png)",
        "",
    ]
    if len(confirm):
        c_seeds, c_table = stage(confirm, confirm_three, "confirmation")
        overlap = sorted(set(c_seeds["seed"]) & set(seeds["seed"]))
        lines += [
            "## The confirmation (fresh seeds)",
            "",
            f"{len(c_table)} world(s) on {int(c_table['seeds'].max())} seeds "
            f"({c_seeds['seed'].min()}-{c_seeds['seed'].max()}) that neither the search nor "
            "any committed study used"
            + (f" (overlap with the search: {overlap})" if overlap else "")
            + ".",
            "",
            *verdict_lines(c_table, "Confirmation"),
            "",
            markdown_table(display_table(c_table)),
            "",
        ]
    if len(table1):
        there = table1_there([*table1, *confirm, *confirm_three])
        csv(there, "table1_paper_like.csv")
        lines += [
            "## Table 1 in the named world `paper_like`",
            "",
            'The confirmed world as `world = "paper_like"` (`sweeps/paper_like.toml`: the '
            "one-handle row; the two- and three-handle rows are the confirmation's cells, "
            "which that world resolves to exactly). IQM [95% percentile bootstrap CI] over "
            "the confirmation's seeds, rank gating.",
            "",
            markdown_table(there),
            "",
        ]
    if mechanism is not None and mechanism_dir is not None:
        fields, arc = mechanism_rows(mechanism_dir, mechanism)
        summary = mechanism_summary(fields, seeds)
        csv(fields, "mechanism_fields.csv")
        csv(arc, "mechanism_arc.csv")
        csv(summary, "mechanism_summary.csv")
        pattern = summary[summary["pattern"]]
        goes = stats.proportion(pattern["failed_goes_to_learned"])
        arc_table = (
            arc.merge(summary[["seed", "pattern", "learned"]], on="seed")
            .query("pattern")
            .assign(position=lambda f: f.groupby("seed").cumcount())
        )
        shapes_row = shapes.set_index("world").loc[mechanism]
        handles_apart = (
            2
            * 100
            * shapes_row["handle_distance"]
            * np.sin(np.radians(shapes_row["separation"] / 2))
        )
        learned = summary["learned"].value_counts()
        arc_mid = arc_table[arc_table["position"] == 4]["success"]
        lines += [
            f"## The mechanism: what the single expert does in `{mechanism}`",
            "",
            "The 1E agents re-run: the actor's equilibrium points over an 11 x 11 lattice of "
            "postures, taken to the hand positions they command, for each shown handle "
            "(`mechanism_fields.csv`), and the grid test at nine handles along the smaller arc "
            "between the pair (`mechanism_arc.csv`).",
            "",
            f"- Seeds with the paper's 1E pattern: {len(pattern)} of {len(summary)}; the handle "
            "learned (the higher success), over all seeds: "
            + ", ".join(f"{c} in {k}/{len(summary)}" for c, k in learned.items())
            + ".",
            f"- One field for both handles: in the seeds with the pattern, the median commanded "
            f"hand position moves {pattern['fields_apart_cm'].median():.1f} cm (median over "
            f"seeds; range {pattern['fields_apart_cm'].min():.1f}-"
            f"{pattern['fields_apart_cm'].max():.1f}) when the shown handle changes, while the "
            f"handles are {handles_apart:.1f} cm apart: the expert's output barely depends on "
            "which handle is shown, so it serves the handle its field happens to reach.",
            f"- In {goes.k}/{goes.n} of those seeds the failed handle's field commands the hand "
            "nearer the learned handle than the failed one (median over postures: "
            f"{pattern['failed_shown_to_learned_cm'].median():.1f} cm from the learned, "
            f"{pattern['failed_shown_to_failed_cm'].median():.1f} cm from the failed).",
            f"- Along the arc, success falls from the learned end to "
            f"{arc_mid.median():.2f} (median over those seeds) half-way; the skill generalises "
            "to the handles near the learned one only.",
            "",
            markdown_table(summary.round(2)),
            "",
            "Success along the arc from h_a (position 0) to h_b (8), seeds with the pattern:",
            "",
            markdown_table(
                arc_table.pivot_table(index="seed", columns="position", values="success")
                .round(2)
                .reset_index()
            ),
            "",
        ]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    return out / "report.md"
