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
  whether the gate's existing ranking of the new input decided the recruitment. The
  **prior class** reads the new top against the new handle's own ranking at ``w1``
  (:func:`prior_class`): *prior top*, *prior runner-up* or *other*, beside the class read
  against the old handle's ranking (the two agree at delta 0, where both handles are one).
- **Forgetting** ``F = p_old(w1) - p_old(end)`` (points of success).
- **Forward transfer** as Continual World defines it (Wolczyk et al. 2021):
  ``FT = (AUC - AUC_b) / (1 - AUC_b)``, ``AUC`` the area under the new handle's success
  over phase 2 divided by its length (:func:`mjx_reach.analysis.continual.phase_auc`),
  ``AUC_b`` the mean over seeds of the same area for the same model trained on the new
  handle alone from scratch for ``T2`` (the stage-1 directory's ``alone-<new>`` cells).
  ``AUC_b`` is itself an estimate from a few seeds, so FT's interval resamples both the
  moved seeds and the baseline's seeds (:func:`transfer_interval`, a two-sample
  bootstrap); holding ``AUC_b`` fixed understates the interval, most where the fresh
  model is near perfect (``1 - AUC_b`` small divides every difference).
- **Time to 85 %**: the first time in the phase at which the new handle's success reaches
  85 %, linearly interpolated between two tests; runs that never reach it count as the
  phase's length (censored: ``reached`` says how many did).
- **Knock-out kept of the new skill**: success on the new handle with its top actor
  expert knocked out / intact success, at the end (seeds with intact success 0 left out).
- **The control**: delta 0 trained like the moves (the same ``ability``). Every class is
  tested against it (:func:`class_against_control`): Fisher's exact test per class (that
  class or not, this delta or the control) and a permutation test of the whole class
  distribution (the chi-square statistic of the table, class labels permuted against the
  delta, a fixed seed); per model, the class against delta over every delta, 0 included.
  A second control, delta 0 with ``ability = "run"`` (``sweeps/
  accommodation_control_run.toml``, its own results directory, :func:`load_control_rows`),
  is a row of that table, tested against the delta-0 control of ``ability = "phase"``: it
  tells the exploration's restart at the switch from drift. A p above 0.05 is no evidence
  that the class does not depend on delta: the tables give p, and no claim here says
  "does not depend".

Claims judged per model (:func:`verdicts`), each one that the data can refute. The
paper's: the runner-up learns the skill in background (without its top actor expert the
old handle keeps at least half its success at the switch, IQM), and new skills grow from
old ones through it (where the old runner-up is recruited, FT's CI lies above 0). The
framing's: assimilation for near moves (delta <= 30: assimilation in at least half the
seeds), accommodation for far ones (delta >= 135: accommodation in at least half), latent
duplication as a route (at some delta the old runner-up is recruited more often than
chance among the experts other than the old top, below). And: positive transfer for near
moves (FT's CI above 0), the old skill kept (forgetting <= 10 points, IQM, at every
delta). Two read the class against the control: the class depends on delta (the
permutation test of class against delta, p < 0.05), and far moves change the class
against delta 0 (p < 0.05 at every far delta): "accommodation at far moves" can pass its
count while the control, with the handle left in place, ends the same way.

Issue 30 ("statistics that test what they say") added, after the study's results existed:
the prior class, the tests against the control and the ``ability = "run"`` control, the
two-sample interval of FT, the Wilson interval on every k/n, and the runner-up's test
against 1/(E-1).

**Why the runner-up is tested against 1/(E-1)**. The first reading compared
the old runner-up's wins among all seeds with 1/E (25 % with 4 experts). But under eq. 10
the old top is almost never kept (3 of 112 seeds of 4E rank b = 6, pooled over the
deltas): once the old top is out, a new top drawn at random among the other E - 1 experts
is the runner-up with chance 1/(E-1) (33 %), so a runner-up share of all seeds at 1/3 is
what chance gives, not a route. The test therefore takes the seeds whose new top is not
the old top and compares the runner-up's share of them with 1/(E-1): its Wilson interval
and an exact two-sided binomial test (``scipy.stats.binomtest``; two-sided so that it
agrees with the 95 % interval beside it); the route holds at some delta if the share
lies above 1/(E-1) with p < 0.05 after Holm's correction over the deltas tested (the
claim is "at some delta": the smallest p times their number). The share of all seeds
against 1/E stays a column of :func:`runner_up_table`. With two experts the runner-up is
the only other expert: untested.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats as scipy_stats  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402
from mjx_reach.analysis.continual import (  # noqa: E402
    baseline_text,
    forward_transfer,
    parse_phases,
    phase_auc,
    stratified_transfer,
    transfer_interval,
)
from mjx_reach.analysis.format import iqm_ci  # noqa: E402
from mjx_reach.analysis.plotting import iqm_errorbar  # noqa: E402
from mjx_reach.analysis.results import (  # noqa: E402
    Results,
    ResultsError,
    condition_angles,
    load_results,
)
from mjx_reach.sweep.store import read_manifest  # noqa: E402

OLD = "right"
"""The first skill's handle."""
CRITERION = 0.85
"""Success that counts as learned (the paper's 85 %)."""
ASSIMILATION, DUPLICATION, ACCOMMODATION = "assimilation", "latent duplication", "accommodation"
CLASSES = (ASSIMILATION, DUPLICATION, ACCOMMODATION)
PRIOR_TOP, PRIOR_RUNNER_UP, PRIOR_OTHER = "prior top", "prior runner-up", "other"
PRIOR_CLASSES = (PRIOR_TOP, PRIOR_RUNNER_UP, PRIOR_OTHER)
"""The new top against the new handle's own ranking at the switch (:func:`prior_class`)."""
ALPHA = 0.05
"""The tests' level (two-sided)."""
N_PERMUTATIONS = 9999
"""Random permutations of a permutation test (seed 0: the same p on every run)."""


def chance(n_experts: int) -> dict[str, float]:
    """Class fractions of a new top expert drawn at random among ``n_experts``: 1/E for
    the old top and for the old runner-up, the rest for accommodation (25 / 25 / 50 % with
    the paper's 4)."""
    one = 1.0 / n_experts
    return {ASSIMILATION: one, DUPLICATION: one, ACCOMMODATION: max(1.0 - 2 * one, 0.0)}


def chance_among_others(n_experts: int) -> float:
    """The old runner-up's chance among the seeds whose new top is not the old top, with a
    new top drawn at random among the other ``n_experts - 1``: 1/(E-1) (1/3 with 4; 1
    with 2, where the runner-up is the only other expert)."""
    return 1.0 / (n_experts - 1) if n_experts > 1 else float("nan")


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
    candidates = [Path(source), here.parent.parent / source, here.parent / Path(source).name]
    if "exported_from" in results.manifest:  # committed rows: stage 1's are beside them
        candidates.insert(0, candidates.pop())
    for candidate in candidates:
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


def find_controls(results: Results) -> list[Path]:
    """The second delta-0 controls of a moved study: the results directories beside it
    (``results/`` from a sweep, ``data/`` from committed rows) whose sweep started from
    the same stage-1 directory (the same ``init_from``) and whose every done cell is a
    moved cell at delta 0 (``sweeps/accommodation_control_run.toml``)."""
    spec = results.manifest.get("spec", {})
    source = spec.get("init_from")
    here = Path(results.directory).resolve()
    if not source:
        return []
    out = []
    for candidate in sorted(here.parent.iterdir()):
        if candidate.resolve() == here or not (candidate / "manifest.json").exists():
            continue
        try:  # the manifest first: most siblings are other studies, not worth loading
            if read_manifest(candidate).get("spec", {}).get("init_from") != source:
                continue
            other = load_results(candidate)
        except ResultsError:
            continue
        if other.done.empty:
            continue
        moved = moved_cells(other)
        if len(moved) != len(other.done):
            continue

        def at_delta_0(row: pd.Series) -> bool:
            angles = condition_angles(row)
            new = parse_phases(row["phases"])[1][0][0]
            return new in angles and angular_distance(angles[new], angles[OLD]) == 0.0

        if all(at_delta_0(row) for _, row in moved.iterrows()):
            out.append(candidate)
    return out


def load_control_rows(directory: str | Path, first: str | Path | None = None) -> pd.DataFrame:
    """:func:`seed_rows` of a second results directory: the delta-0 control with
    ``ability = "run"`` (``sweeps/accommodation_control_run.toml``), whose cells start from
    the same stage-1 agents; pass them to :func:`class_against_control` beside the
    study's rows."""
    return seed_rows(load_study(directory, first))


def _has_fresh(results: Results) -> bool:
    d = results.done
    return bool(((d["phases"] != "") & ~d["phases"].str.contains("|", regex=False)).any())


def angular_distance(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return float(min(d, 360.0 - d))


def _place(ranking: list[int], new_top: int, classes: tuple[str, str, str]) -> str:
    place = list(ranking).index(int(new_top))
    return classes[min(place, 2)]


def recruitment_class(old_ranking: list[int], new_top: int) -> str:
    """The class of the new top expert given the old handle's experts from the largest
    gate down: ``recruitment_class([2, 0, 3, 1], 0)`` is latent duplication."""
    return _place(old_ranking, new_top, CLASSES)


def prior_class(prior_ranking: list[int], new_top: int) -> str:
    """The class of the new top expert against the new handle's own ranking at the switch
    (its experts from the largest gate down, before any training on it): the prior top,
    the prior runner-up, or other: ``prior_class([1, 3, 0, 2], 3)`` is the prior
    runner-up."""
    return _place(prior_ranking, new_top, PRIOR_CLASSES)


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


def _baseline(fresh: pd.DataFrame, model: str, new: str, seconds: float) -> np.ndarray:
    """The fresh baseline's AUCs (seed order) of ``model`` on handle ``new`` alone for
    ``seconds``: the sample whose mean is ``AUC_b``."""
    f = fresh[
        (fresh["model"] == model)
        & (fresh["condition"] == new)
        & np.isclose(fresh["seconds"].astype(float), seconds)
    ]
    a = f.sort_values("seed")["auc"].to_numpy(float)
    return a[np.isfinite(a)]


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
        base = _baseline(fresh, cell["model"], new, t2)
        baseline = float(base.mean()) if len(base) else np.nan
        prior_ranking = (
            [int(i) for i in np.argsort(-new_prior, kind="stable")] if new_prior is not None else []
        )
        row = {
            "cell_id": cell["cell_id"],
            "model": cell["model"],
            "n_experts": int(cell["n_experts"]),
            "gating": cell["gating"],
            "seed": int(cell["seed"]),
            "experiment": cell["experiment"],
            "ability": cell.get("ability", "run"),
            "new": new,
            "delta": angular_distance(angles[OLD], angles[new]),
            "old_ranking": " ".join(map(str, old_ranking)),
            "old_top": old_ranking[0],
            "old_runner_up": old_ranking[1] if len(old_ranking) > 1 else -1,
            "old_runner_up_gate": float(np.sort(old_gates)[-2]) if old_gates.size > 1 else 0.0,
            "prior_top": int(np.argmax(new_prior)) if new_prior is not None else -1,
            "prior_ranking": " ".join(map(str, prior_ranking)),
            "new_top": new_top,
            "new_top_gate": float(new_gates.max()),
            "class": recruitment_class(old_ranking, new_top) if old_gates.size > 1 else "",
            "prior_class": prior_class(prior_ranking, new_top) if len(prior_ranking) > 1 else "",
            "kept_prior_top": (new_top == int(np.argmax(new_prior)))
            if new_prior is not None
            else np.nan,
            "old_at_switch": success(OLD, w1),
            "old_at_end": success(OLD, end),
            "new_at_switch": success(new, w1),
            "new_at_end": success(new, end),
            "auc": auc,
            "baseline_auc": baseline,
            # the baseline's seeds, which FT's interval resamples (transfer_interval)
            "baseline_aucs": baseline_text(base),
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


def _k_of_n(p: stats.Proportion) -> str:
    """``"9/16 [33, 77]"``: k/n with its 95% Wilson interval in percent."""
    if p.n == 0:
        return "0/0"
    return f"{p.k}/{p.n} [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}]"


def _p_text(p: float) -> str:
    if not np.isfinite(p):
        return "-"
    return f"{p:.2g}" if p < 0.001 else f"{p:.3f}"


def _rounded(p: float) -> float:
    """A p value to 4 significant digits (small ones stay visible)."""
    return float(f"{p:.4g}")


def _abilities(frame: pd.DataFrame) -> pd.Series:
    """Each row's ability (``""`` where the rows do not say: hand-made tables)."""
    if "ability" not in frame:
        return pd.Series("", index=frame.index)
    return frame["ability"].fillna("").astype(str)


def _main_ability(frame: pd.DataFrame) -> str:
    """The ability the moves of ``frame`` (one model) were trained with: the commonest
    among its rows with delta > 0 (among all its rows where it has no move)."""
    ability = _abilities(frame)
    moves = ability[frame["delta"] > 0]
    pick = moves if len(moves) else ability
    return str(pick.mode().iloc[0]) if len(pick) else ""


def _study_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows of one model trained with its moves' ability (a second control left out)."""
    return frame[_abilities(frame) == _main_ability(frame)]


# ------------------------------------------------------------------ the runner-up
class RunnerUp(NamedTuple):
    """The old runner-up's wins at one delta: ``old_top`` (seeds whose new top is the old
    top, of all), ``among_others`` (runner-up wins of the seeds whose new top is not the
    old top), ``chance`` (1/(E-1)) and ``p`` (exact two-sided binomial test of
    ``among_others`` against ``chance``; NaN with two experts or no such seed), and the
    first reading: ``of_all`` (runner-up wins of all seeds) against ``chance_all`` (1/E)."""

    old_top: stats.Proportion
    among_others: stats.Proportion
    chance: float
    p: float
    of_all: stats.Proportion
    chance_all: float

    @property
    def above_chance(self) -> bool:
        """The runner-up's share of the others lies above 1/(E-1), p < :data:`ALPHA`."""
        return bool(self.among_others.fraction > self.chance and self.p < ALPHA)


def runner_up_test(classes, n_experts: int) -> RunnerUp:
    """:class:`RunnerUp` of one delta's seeds (their classes against the old ranking).
    Worked: 0 old tops, 9 runner-ups and 7 others of 16 with 4 experts: 9/16 of the
    others, Wilson [33, 77] %, against 1/3: p = 0.064 (not above chance); 14/16: p =
    1.2e-5."""
    classes = pd.Series(np.asarray(classes, object))
    others = classes[classes != ASSIMILATION]
    among = stats.proportion(others == DUPLICATION)
    chance_others = chance_among_others(n_experts)
    p = float("nan")
    if n_experts > 2 and among.n:
        p = float(scipy_stats.binomtest(among.k, among.n, chance_others).pvalue)
    return RunnerUp(
        stats.proportion(classes == ASSIMILATION),
        among,
        chance_others,
        p,
        stats.proportion(classes == DUPLICATION),
        1.0 / n_experts,
    )


def runner_up_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per multi-expert model and delta: the old top kept, the old runner-up's share of
    the seeds whose new top is not the old top against 1/(E-1) (Wilson interval, exact
    binomial p), and its share of all seeds against 1/E (the first reading), k/n (% [95%
    Wilson CI])."""
    out = []
    for model, m in rows[rows["n_experts"] > 1].groupby("model", sort=True):
        m = _study_rows(m)
        n_experts = int(m["n_experts"].iloc[0])
        for delta, g in m.groupby("delta", sort=True):
            r = runner_up_test(g["class"], n_experts)
            out.append(
                {
                    "model": model,
                    "delta (deg)": int(delta),
                    "seeds": len(g),
                    "old top kept": _proportion_text(g["class"] == ASSIMILATION),
                    "runner-up of the others": _proportion_text(
                        g.loc[g["class"] != ASSIMILATION, "class"] == DUPLICATION
                    ),
                    "chance of the others 1/(E-1) %": round(100 * r.chance, 1),
                    "p (binomial, two-sided)": _p_text(r.p),
                    "runner-up above chance": r.above_chance,
                    "runner-up of all seeds": _proportion_text(g["class"] == DUPLICATION),
                    "chance of all 1/E %": round(100 * r.chance_all, 1),
                }
            )
    return pd.DataFrame(out)


def _holm_smallest(ps: list[float]) -> float:
    """The smallest of ``ps`` after Holm's correction (its first step: times their
    number, at most 1): below :data:`ALPHA` iff Holm rejects at least one."""
    ps = [p for p in ps if np.isfinite(p)]
    return min(1.0, len(ps) * min(ps)) if ps else float("nan")


# ------------------------------------------------------------------ classes against the control
def _chi_square(labels: np.ndarray, groups: np.ndarray, n_labels: int, n_groups: int, axis=-1):
    """The chi-square statistic of the labels-by-groups table (vectorised over leading
    axes: the permutations); cells with no expected count add nothing."""
    labels = np.moveaxis(np.asarray(labels), axis, -1)
    x = (labels[..., :, None] == np.arange(n_labels)).astype(np.float64)
    y = (np.asarray(groups)[:, None] == np.arange(n_groups)).astype(np.float64)
    table = np.einsum("...nc,ng->...gc", x, y)
    expected = table.sum(-1, keepdims=True) * table.sum(-2, keepdims=True) / labels.shape[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(expected > 0, (table - expected) ** 2 / expected, 0.0)
    return terms.sum(axis=(-2, -1))


def class_permutation_p(labels, groups, n_resamples: int = N_PERMUTATIONS, seed: int = 0) -> float:
    """p of a permutation test of independence between ``labels`` (the classes) and
    ``groups`` (delta, or delta and ability): the chi-square statistic of their table,
    the labels permuted against the groups (``scipy.stats.permutation_test``, pairings,
    ``n_resamples`` permutations from ``seed``; exact where there are fewer). 1 when every
    label is the same (nothing to tell apart); NaN with fewer than two groups."""
    labels = pd.factorize(pd.Series(np.asarray(labels, object)))[0]
    groups = pd.factorize(pd.Series(np.asarray(groups, object)))[0]
    n_labels, n_groups = int(labels.max()) + 1 if labels.size else 0, len(set(groups))
    if n_groups < 2:
        return float("nan")
    if n_labels < 2:
        return 1.0

    def statistic(x, axis=-1):
        return _chi_square(x, groups, n_labels, n_groups, axis)

    res = scipy_stats.permutation_test(
        (labels,),
        statistic,
        permutation_type="pairings",
        vectorized=True,
        n_resamples=n_resamples,
        alternative="greater",
        batch=500,
        random_state=np.random.default_rng(seed),
    )
    return float(res.pvalue)


def fisher_p(k: int, n: int, k0: int, n0: int) -> float:
    """Fisher's exact test (two-sided) of k of n against k0 of n0: the 2x2 table (in the
    class or not, this group or the control). 1 for equal counts of equal numbers."""
    if n == 0 or n0 == 0:
        return float("nan")
    return float(scipy_stats.fisher_exact([[k, n - k], [k0, n0 - k0]]).pvalue)


def class_against_delta(rows: pd.DataFrame, column: str = "class", seed: int = 0) -> pd.DataFrame:
    """Per multi-expert model: the permutation test of the class (``column``: ``class``
    against the old ranking, ``prior_class`` against the new handle's) against delta,
    every delta of the moves' ability, 0 included: deltas, seeds and p."""
    out = []
    for model, m in rows[rows["n_experts"] > 1].groupby("model", sort=True):
        m = _study_rows(m)
        m = m[m[column].astype(str) != ""]
        out.append(
            {
                "model": model,
                "deltas": m["delta"].nunique(),
                "seeds": len(m),
                "p (class against delta, permutation)": class_permutation_p(
                    m[column], m["delta"], seed=seed
                ),
            }
        )
    return pd.DataFrame(out)


def class_against_control(
    rows: pd.DataFrame,
    control: pd.DataFrame | None = None,
    column: str = "class",
    seed: int = 0,
) -> pd.DataFrame:
    """Per multi-expert model, delta and ability: the seeds in each class (k/n, % [95%
    Wilson CI]), Fisher's exact p per class against the control (delta 0 trained with
    the moves' ability: that class or not, this row or the control), the permutation p of
    the whole class distribution against the control's, and, per model, the permutation
    p of the class against delta over every delta (:func:`class_against_delta`).

    ``control``: the rows of a second directory (:func:`load_control_rows`), the delta-0
    control with ``ability = "run"``; its rows (and any in ``rows`` trained with another
    ability than the moves) are rows of the table, tested against the same control.
    ``column``: ``class`` (the old handle's ranking) or ``prior_class`` (the new one's)."""
    classes = PRIOR_CLASSES if column == "prior_class" else CLASSES
    frames = [f[f["n_experts"] > 1] for f in (rows, control) if f is not None and len(f)]
    if not frames:
        return pd.DataFrame()
    every = pd.concat(frames, ignore_index=True)
    every = every[every[column].astype(str) != ""]
    if every.empty:
        return pd.DataFrame()
    overall = class_against_delta(every, column, seed).set_index("model")
    out = []
    for model, m in every.groupby("model", sort=True):
        main = _main_ability(m)
        ability = _abilities(m)
        reference = m[(m["delta"] == 0) & (ability == main)]
        groups = sorted(
            {(float(d), a) for d, a in zip(m["delta"], ability, strict=True)},
            key=lambda x: (x[1] != main, x[1], x[0]),
        )
        for delta, a in groups:
            g = m[(m["delta"] == delta) & (ability == a)]
            is_control = delta == 0 and a == main
            row = {
                "model": model,
                "delta (deg)": int(delta),
                "ability": a,
                "against": "(the control)"
                if is_control
                else f"delta 0, ability {main}"
                if len(reference)
                else "-",
                "seeds": len(g),
            }
            for c in classes:
                row[c] = _proportion_text(g[column] == c)
            for c in classes:
                p = float("nan")
                if not is_control and len(reference):
                    p = fisher_p(
                        int((g[column] == c).sum()),
                        len(g),
                        int((reference[column] == c).sum()),
                        len(reference),
                    )
                row[f"Fisher p: {c}"] = _rounded(p)
            p = float("nan")
            if not is_control and len(reference):
                both = pd.concat([g, reference])
                side = np.r_[np.ones(len(g), int), np.zeros(len(reference), int)]
                p = class_permutation_p(both[column], side, seed=seed)
            row["p against the control (permutation)"] = _rounded(p)
            row["p class against delta (permutation, model)"] = _rounded(
                float(overall.loc[model, "p (class against delta, permutation)"])
            )
            out.append(row)
    return pd.DataFrame(out)


def _transfer(frame: pd.DataFrame, fresh: pd.DataFrame | None = None) -> stats.Aggregate:
    """FT of the seeds of ``frame`` (one model; any deltas: one stratum per new handle and
    phase length), its interval resampling the baseline too. The baseline's seeds come
    from ``fresh`` or from the rows' ``baseline_aucs``; rows without either (hand-made
    tables with only ``forward_transfer``) get the interval that holds the baseline fixed."""
    if "auc" not in frame or (fresh is None and "baseline_aucs" not in frame):
        return stats.aggregate(frame["forward_transfer"].dropna())

    def from_fresh(key) -> np.ndarray:
        model, new, t2 = key
        return _baseline(fresh, model, new, float(t2))

    by = ["model", "new", "phase_seconds"]
    return stratified_transfer(frame, by, baseline=None if fresh is None else from_fresh)


def _ft_text(agg: stats.Aggregate) -> str:
    return f"{agg.iqm:.2f} [{agg.ci_low:.2f}, {agg.ci_high:.2f}]"


# ------------------------------------------------------------------ tables
def recruitment_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per multi-expert model and delta: the seeds in each recruitment class, k/n (% [95%
    Wilson CI]), and the new top read against the new handle's own ranking at the switch:
    its prior top (the existing ranking of the new input decided), its prior runner-up, or
    another expert."""
    multi = rows[rows["n_experts"] > 1]
    out = []
    for (model, delta), g in multi.groupby(["model", "delta"], sort=True):
        prior = g["prior_class"] if "prior_class" in g else pd.Series(dtype=object)
        prior = prior[prior.astype(str) != ""]
        out.append(
            {
                "model": model,
                "delta (deg)": int(delta),
                **{c: _proportion_text(g["class"] == c) for c in CLASSES},
                "new top = prior top of the new handle": _proportion_text(
                    g["kept_prior_top"].dropna().astype(bool)
                ),
                "new top = prior runner-up of the new handle": _proportion_text(
                    prior == PRIOR_RUNNER_UP
                ),
                "new top = other for the new handle": _proportion_text(prior == PRIOR_OTHER),
                "seeds": len(g),
            }
        )
    return pd.DataFrame(out)


def by_class_table(rows: pd.DataFrame) -> pd.DataFrame:
    """What goes with each recruitment class, per multi-expert model, over every move
    (delta > 0): seeds, how often the new top was the new handle's prior top, success on
    the new handle before training on it, the old skill kept without its top actor expert
    at the switch (the latent duplication the runner-up had), and the transfer; IQM [95%
    CI] over the class's seeds (FT's interval resamples each delta's baseline seeds too)."""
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
                "forward transfer FT": iqm_ci(_transfer(g), 1.0, n=False, digits=2),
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
    training on it and at the end, forward transfer (its interval resampling the fresh
    baseline's seeds as well as the moved ones: :func:`transfer_interval`), time to 85 %
    against the fresh model's, forgetting of the old handle, and the knock-out kept of the
    new skill; k/n (% [95% Wilson CI]) of the runs that reached 85 %."""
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
                    transfer_interval(g["auc"], _baseline(fresh, model, new, t2)),
                    1.0,
                    n=False,
                    digits=2,
                ),
                "time to 85 % (s)": iqm_ci(stats.aggregate(moved_t), 1.0, n=False, digits=0),
                "fresh time to 85 % (s)": iqm_ci(stats.aggregate(fresh_t), 1.0, n=False, digits=0)
                if len(f)
                else "-",
                "reached 85 %": _proportion_text(g["t85"].notna()),
                "fresh reached 85 %": _proportion_text(f["t85"].notna()) if len(f) else "-",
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


def verdicts(rows: pd.DataFrame, fresh: pd.DataFrame | None = None) -> pd.DataFrame:
    """The framing's claims, judged per multi-expert model: holds / fails, or untested
    where the data has nothing to judge (no move in range, no baseline, no knock-out),
    with the numbers that decide it (see the module docstring for each criterion). FT's
    intervals resample the fresh baseline's seeds: from ``fresh``, else from the rows'
    ``baseline_aucs``. Rows of another ability than the moves' (a second control) are
    left out."""
    out = []
    for model, g in rows[rows["n_experts"] > 1].groupby("model", sort=True):
        g = _study_rows(g)
        n_experts = int(g["n_experts"].iloc[0])
        moves = g[g["delta"] > 0]
        near = moves[moves["delta"] <= NEAR]
        far = moves[moves["delta"] >= FAR]
        control = g[g["delta"] == 0]

        def share(frame, c):
            return stats.proportion(frame["class"] == c)

        def by_delta(frame, c):
            return {d: share(x, c) for d, x in frame.groupby("delta")}

        near_a, far_c = by_delta(near, ASSIMILATION), by_delta(far, ACCOMMODATION)
        runner = {d: runner_up_test(x["class"], n_experts) for d, x in moves.groupby("delta")}
        holm = _holm_smallest([r.p for r in runner.values()])
        tested = sum(bool(np.isfinite(r.p)) for r in runner.values())
        dup_route = [
            d
            for d, r in runner.items()
            if r.among_others.fraction > r.chance and r.p * tested < ALPHA
        ]
        ft_near = {
            d: _transfer(x, fresh)
            for d, x in near.groupby("delta")
            if x["forward_transfer"].notna().sum() > 1
        }
        forget = {
            d: stats.iqm(x["forgetting"].dropna())
            for d, x in moves.groupby("delta")
            if x["forgetting"].notna().any()
        }
        labelled = g[g["class"].astype(str) != ""]
        depends = (
            class_permutation_p(labelled["class"], labelled["delta"])
            if labelled["delta"].nunique() > 1
            else float("nan")
        )
        far_vs_control = {}
        if len(control):
            for d, x in far.groupby("delta"):
                both = pd.concat([x, control])
                side = np.r_[np.ones(len(x), int), np.zeros(len(control), int)]
                far_vs_control[d] = class_permutation_p(both["class"], side)

        def listing(values: dict, fmt) -> str:
            return "; ".join(f"{d:g}: {fmt(v)}" for d, v in values.items())

        # the stage-1 agent is one per seed: its knock-out once per seed
        per_seed = g.drop_duplicates("seed")["old_kept_at_switch"].dropna()
        background = stats.aggregate(per_seed)
        dup_ft = _transfer(
            moves[(moves["class"] == DUPLICATION) & moves["forward_transfer"].notna()], fresh
        )
        chance_others = chance_among_others(n_experts)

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
                listing(near_a, _k_of_n),
            ),
            (
                "far-accommodated",
                "far moves (delta >= 135) are accommodated: an expert ranked 3rd or lower wins in "
                ">= half the seeds",
                None if not far_c else all(p.fraction >= 0.5 for p in far_c.values()),
                listing(far_c, _k_of_n),
            ),
            (
                "far-vs-control",
                "far moves (delta >= 135) change the class: at every far delta the class "
                "distribution differs from the delta-0 control's (permutation test, p < 0.05)",
                None if not far_vs_control else all(p < ALPHA for p in far_vs_control.values()),
                listing(far_vs_control, lambda p: f"p = {_p_text(p)}")
                if far_vs_control
                else "no far move or no delta-0 control",
            ),
            (
                "class-depends-on-delta",
                "the class depends on delta (permutation test of class against delta, every "
                "delta with 0, chi-square statistic, p < 0.05; a larger p shows no dependence "
                "and no independence either)",
                None if not np.isfinite(depends) else depends < ALPHA,
                f"p = {_p_text(depends)} (n={len(labelled)}, {labelled['delta'].nunique()} deltas)"
                if np.isfinite(depends)
                else "fewer than two deltas",
            ),
            (
                "duplication-route",
                "latent duplication is a route: at some delta the old runner-up wins more often "
                "than chance among the seeds whose new top is not the old top (share above "
                f"1/(E-1) = {100 * chance_others:.0f} %, exact two-sided binomial p < 0.05 "
                "after Holm over the deltas)",
                None if not runner or n_experts < 3 else bool(dup_route),
                listing(
                    runner,
                    lambda r: (
                        f"{_k_of_n(r.among_others)} p={_p_text(r.p)} (of all {_k_of_n(r.of_all)})"
                    ),
                )
                + (
                    f"; Holm-adjusted smallest p = {_p_text(holm)} ({tested} deltas)"
                    if tested
                    else ""
                ),
            ),
            (
                "duplication-transfer",
                "the paper: new skills from old via the runner-up: where the old runner-up wins, "
                "the new skill comes faster than from scratch (FT's 95% CI above 0, the seeds "
                "of every move pooled, the baseline's seeds resampled)",
                None if dup_ft.n < 2 or not np.isfinite(dup_ft.ci_low) else dup_ft.ci_low > 0,
                f"{_ft_text(dup_ft)} (n={dup_ft.n})"
                if dup_ft.n
                else "no seed with both a runner-up win and a baseline",
            ),
            (
                "near-transfer",
                "near moves transfer forward: FT's 95% CI above 0 (the baseline's seeds resampled)",
                None if not ft_near else all(a.ci_low > 0 for a in ft_near.values()),
                listing(ft_near, _ft_text),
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
    ax_ft.set_ylabel("forward transfer FT, IQM, 95% CI")
    ax_ft.set_title("New handle against a fresh model", fontsize=9)
    ax_f.axhline(0, color="grey", lw=0.8)
    ax_f.set_xlabel("delta (degrees)")
    ax_f.set_ylabel("forgetting of the old handle (points), IQM, 95% CI")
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
