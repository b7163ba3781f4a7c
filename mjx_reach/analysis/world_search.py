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

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402
from mjx_reach.analysis.results import Results, cell_geometry, condition_angles  # noqa: E402

PAIR = ("h_a", "h_b")
"""The search's pair of handles (its own conditions)."""
THIRD = "h_c"
"""The third handle of the three-handle result."""
PAPER_LEARNED, PAPER_FAILED = 0.75, 0.25
"""The paper's 1-expert pattern: one handle learned (>= 75 %), the other not (<= 25 %)."""
SUCCESS = 0.85
"""A handle learned by the 4-expert model (the worlds study's rule)."""
MOST = 0.5
"""'Most seeds': more than half."""


def pair_shape(a: float, b: float) -> tuple[float, float]:
    """(separation, rotation) of a pair of handle angles (degrees): the smaller arc
    between them and the direction of its bisector, in [0, 360)."""
    d = (b - a) % 360.0
    if d > 180.0:
        a, d = b, 360.0 - d
    return float(d), float((a + d / 2.0) % 360.0)


def worlds(results: Results) -> pd.DataFrame:
    """One row per world (variant): geometry, the handles' angles, the pair's separation
    and rotation, and how far inside the eye map's window each trained handle is seen
    (grid spacings; the sweep refuses a world under
    :data:`mjx_reach.world.geometry.GAZE_INSIDE_SPACINGS`)."""
    from mjx_reach.world.geometry import Arm

    arm = Arm.from_mjcf()
    rows = []
    for variant, cell in results.done.groupby("variant", sort=False).head(1).set_index(
        "variant"
    ).iterrows():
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
    """One row per (world, seed) of the two-handle experiment: the 1E and 4E success of
    each handle, the 4E's top actor expert of each, and the halves and the whole of the
    paper's pattern."""
    ev = results.final_eval()
    ev = ev[ev["conditions"] == "+".join(PAIR)]
    rows = []
    for (world, seed), g in ev.groupby(["variant", "seed"], sort=False):
        row: dict = {"world": world, "seed": int(seed)}
        for n, label in ((1, "1E"), (4, "4E")):
            m = g[g["n_experts"] == n].set_index("condition")
            for c in PAIR:
                row[f"{label}_{c}"] = float(m.loc[c, "success"]) if c in m.index else np.nan
            if n > 1 and set(PAIR) <= set(m.index):
                row["4E_actors_apart"] = bool(m.loc[PAIR[0], "actor_expert"] != m.loc[PAIR[1], "actor_expert"])
        rows.append(row)
    seeds = pd.DataFrame(rows)
    one = seeds[[f"1E_{c}" for c in PAIR]].to_numpy()
    four = seeds[[f"4E_{c}" for c in PAIR]].to_numpy()
    seeds["one_expert_pattern"] = (one.max(1) >= PAPER_LEARNED) & (one.min(1) <= PAPER_FAILED)
    seeds["one_expert_lenient"] = one.min(1) <= 0.5
    seeds["four_expert_both"] = four.min(1) >= SUCCESS
    seeds["four_expert_half"] = seeds["four_expert_both"] & seeds["4E_actors_apart"].fillna(False)
    seeds["whole_pattern"] = seeds["one_expert_pattern"] & seeds["four_expert_half"]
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
    pattern (and, with ``three``, the three-handle result), beside the world's shape."""
    rows = []
    for world, g in seeds.groupby("world", sort=False):
        row = {"world": world}
        for column in [*HALVES, "one_expert_lenient", "four_expert_both"]:
            p = stats.proportion(g[column])
            row.update({column: p.k, f"{column}_low": p.ci_low, f"{column}_high": p.ci_high})
        row["seeds"] = len(g)
        if three is not None and not three.empty:
            t = three[three["world"] == world]
            p = stats.proportion(t["three_all"])
            row.update({"three_all": p.k, "three_all_low": p.ci_low, "three_all_high": p.ci_high,
                        "three_seeds": len(t)})
        rows.append(row)
    table = pd.DataFrame(rows)
    return shapes.merge(table, on="world")


def ranked(table: pd.DataFrame) -> pd.DataFrame:
    """Worlds best first: the whole pattern's fraction, then its Wilson lower end, then the
    1-expert half (the half that no distance moved)."""
    t = table.assign(_f=table["whole_pattern"] / table["seeds"])
    return t.sort_values(
        ["_f", "whole_pattern_low", "one_expert_pattern"], ascending=False, kind="stable"
    ).drop(columns="_f")


def k_of_n(k: int, n: int) -> str:
    """``"5/16 (31 %, [14, 56])"``: k of n with its Wilson interval in per cent."""
    p = stats.proportion_of(k, n)
    return f"{k}/{n} ({100 * p.fraction:.0f} %, [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}])"


def display_table(table: pd.DataFrame) -> pd.DataFrame:
    """The world table as the report prints it: k/n (%, Wilson CI) per half."""
    out = table[["world", "handle_distance", "separation", "rotation", "gaze_inside_min"]].copy()
    out["handle_distance"] = (100 * out["handle_distance"]).round(1)
    out = out.rename(columns={"handle_distance": "d (cm)", "gaze_inside_min": "eye map margin"})
    out["eye map margin"] = out["eye map margin"].round(1)
    for column, label in HALVES.items():
        out[label] = [k_of_n(k, n) for k, n in zip(table[column], table["seeds"], strict=True)]
    if "three_all" in table:
        out["4E three >= 85 %"] = [
            k_of_n(int(k), int(n)) if n == n else ""
            for k, n in zip(table["three_all"].fillna(0), table["three_seeds"], strict=True)
        ]
    return out


def map_figure(table: pd.DataFrame):
    """The objective over the space: rows = the 1E half, the 4E half and the whole
    pattern; columns = handle distances; x = the pair's rotation, one line per separation,
    the band its 95% Wilson interval over seeds (a count of seeds, not an IQM)."""
    distances = sorted(table["handle_distance"].unique())
    fig, axes = plt.subplots(
        len(HALVES), len(distances), figsize=(4.2 * len(distances), 2.6 * len(HALVES)),
        squeeze=False, sharey=True,
    )
    colours = plt.get_cmap("viridis")
    separations = sorted(table["separation"].unique())
    for j, d in enumerate(distances):
        sub = table[table["handle_distance"] == d]
        for i, (column, label) in enumerate(HALVES.items()):
            ax = axes[i, j]
            for k, sep in enumerate(separations):
                s = sub[sub["separation"] == sep].sort_values("rotation")
                if s.empty:
                    continue
                colour = colours(k / max(1, len(separations) - 1))
                frac = s[column] / s["seeds"]
                ax.plot(s["rotation"], 100 * frac, "o-", color=colour, label=f"s = {sep:g} deg")
                ax.fill_between(
                    s["rotation"], 100 * s[f"{column}_low"], 100 * s[f"{column}_high"],
                    color=colour, alpha=0.15,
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
    axes[0, -1].legend(fontsize=7, loc="upper right")
    fig.suptitle(
        "World search: % of 16 seeds (count of seeds, 95% Wilson band); dotted: most seeds",
        fontsize=9,
    )
    fig.tight_layout()
    return fig
