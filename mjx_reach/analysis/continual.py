"""Sequential training: forgetting and forward transfer as Continual World defines them
(Wolczyk et al. 2021), per model with bootstrap CIs over seeds (issue 13).

With ``p_i(t)`` the noise-free test success on skill (condition) ``i`` at time ``t``, and
skill ``i`` trained in phase ``[s_i, e_i]`` of a sequence:

- forgetting ``F_i = p_i(e_i) - p_i(end of training)``: what later phases took away;
- forward transfer ``FT_i = (AUC_i - AUC_i^b) / (1 - AUC_i^b)``, where ``AUC_i`` is the
  area under ``p_i`` during its phase divided by the phase's length (the trapezoid rule
  over the tests inside it; the sweep tests at every phase's end and before training), and
  ``AUC_i^b`` the same area for the same model trained on skill ``i`` alone from scratch
  for as long (a one-phase sequence or an experiment of that one condition in the same
  sweep; the mean over its seeds).

A skill is a condition trained in exactly one phase of its sequence.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402
from mjx_reach.analysis.format import iqm_ci  # noqa: E402
from mjx_reach.analysis.plotting import iqm_errorbar  # noqa: E402
from mjx_reach.analysis.results import Results  # noqa: E402

MODEL_KEYS = ["n_experts", "gating", "variant"]


def parse_phases(label: str) -> list[tuple[tuple[str, ...], float]]:
    """``"left:4000|right:4000"`` -> ``[(("left",), 4000.0), (("right",), 4000.0)]``."""
    if not label:
        return []
    out = []
    for part in label.split("|"):
        conditions, seconds = part.rsplit(":", 1)
        out.append((tuple(conditions.split("+")), float(seconds)))
    return out


def phase_auc(seconds: np.ndarray, success: np.ndarray, start: float, end: float) -> float:
    """Area under ``success`` over ``[start, end]`` divided by its length: the trapezoid
    rule over the points inside it (both ends included); NaN without two points."""
    seconds, success = np.asarray(seconds, float), np.asarray(success, float)
    inside = (seconds >= start - 1e-9) & (seconds <= end + 1e-9)
    t, p = seconds[inside], success[inside]
    order = np.argsort(t)
    t, p = t[order], p[order]
    if end <= start or t.size < 2 or not (np.isclose(t[0], start) and np.isclose(t[-1], end)):
        return float("nan")  # without a test at both ends the area is not the phase's
    return float(np.sum(np.diff(t) * (p[1:] + p[:-1]) / 2) / (end - start))


def forgetting(at_phase_end: float, at_end: float) -> float:
    return float(at_phase_end - at_end)


def forward_transfer(auc: float, baseline_auc: float) -> float:
    """``(AUC - AUC^b) / (1 - AUC^b)``; NaN when the baseline is already perfect."""
    if not np.isfinite(baseline_auc) or baseline_auc >= 1.0:
        return float("nan")
    return float((auc - baseline_auc) / (1.0 - baseline_auc))


def success_curves(results: Results) -> pd.DataFrame:
    """Every test of every done cell: cell_id, condition, seconds, success."""
    ev = results.evals
    ev = ev[ev["cell_id"].isin(results.done["cell_id"])]
    out = ev[["cell_id", "condition", "window", "success"]].copy()
    out["seconds"] = out["window"] * results.window_seconds
    return out


def skill_rows(results: Results) -> pd.DataFrame:
    """One row per (sequence cell, skill): its phase, success at the phase's end and at
    the end of training, forgetting and the AUC over the phase."""
    curves = success_curves(results)
    rows = []
    for _, cell in results.done.iterrows():
        phases = parse_phases(cell["phases"])
        if len(phases) < 2:
            continue
        mine = curves[curves["cell_id"] == cell["cell_id"]]
        trained = [c for conditions, _ in phases for c in conditions]
        start = 0.0
        for index, (conditions, seconds) in enumerate(phases):
            end = start + seconds
            for condition in conditions:
                if trained.count(condition) != 1:
                    continue
                p = mine[mine["condition"] == condition].sort_values("seconds")
                at_end_of_phase = p.loc[np.isclose(p["seconds"], end), "success"]
                rows.append(
                    {
                        "cell_id": cell["cell_id"],
                        **{k: cell[k] for k in ["experiment", *MODEL_KEYS, "model", "seed"]},
                        "condition": condition,
                        "phase": index,
                        "phase_start": start,
                        "phase_seconds": seconds,
                        "at_phase_end": float(at_end_of_phase.iloc[0])
                        if len(at_end_of_phase)
                        else np.nan,
                        "at_end": float(p["success"].iloc[-1]),
                        "auc": phase_auc(p["seconds"], p["success"], start, end),
                    }
                )
            start = end
    frame = pd.DataFrame(rows)
    if not frame.empty:
        frame["forgetting"] = frame["at_phase_end"] - frame["at_end"]
    return frame


def baseline_auc(results: Results, model: dict, condition: str, seconds: float) -> float:
    """Mean over seeds of the AUC over ``[0, seconds]`` of the same model trained on
    ``condition`` alone (a one-phase sequence or experiment of that condition)."""
    d = results.done
    keep = (d["conditions"] == condition) & (d["phases"].str.count(r"\|") == 0)
    # as long as the phase: its ability schedule is then the one a fresh start gets
    keep &= np.isclose(d["train_seconds"].astype(float), seconds)
    for key, value in model.items():
        keep &= d[key] == value
    ids = set(d.loc[keep, "cell_id"])
    if not ids:
        return float("nan")
    curves = success_curves(results)
    curves = curves[curves["cell_id"].isin(ids) & (curves["condition"] == condition)]
    aucs = [
        phase_auc(g["seconds"], g["success"], 0.0, seconds) for _, g in curves.groupby("cell_id")
    ]
    aucs = [a for a in aucs if np.isfinite(a)]
    return float(np.mean(aucs)) if aucs else float("nan")


def transfer_rows(results: Results) -> pd.DataFrame:
    """:func:`skill_rows` with the baseline AUC and the forward transfer of each row."""
    skills = skill_rows(results)
    if skills.empty:
        return skills
    cache: dict[tuple, float] = {}
    baselines = []
    for _, row in skills.iterrows():
        key = (row["model"], row["condition"], row["phase_seconds"])
        if key not in cache:
            model = {k: row[k] for k in [*MODEL_KEYS, "model"]}
            cache[key] = baseline_auc(results, model, row["condition"], row["phase_seconds"])
        baselines.append(cache[key])
    skills["baseline_auc"] = baselines
    skills["forward_transfer"] = [
        forward_transfer(a, b) for a, b in zip(skills["auc"], skills["baseline_auc"], strict=True)
    ]
    return skills


def continual_table(results: Results) -> pd.DataFrame:
    """Per sequence, model and skill: forgetting and forward transfer, IQM [95% CI] over
    seeds, with the success at the phase's end and at the end of training."""
    t = transfer_rows(results)
    if t.empty:
        return pd.DataFrame()
    rows = []
    for (experiment, model, condition), g in t.groupby(
        ["experiment", "model", "condition"], sort=False
    ):
        rows.append(
            {
                "sequence": experiment,
                "model": model,
                "skill": condition,
                "phase": int(g["phase"].iloc[0]),
                "success at phase end %": iqm_ci(stats.aggregate(g["at_phase_end"]), n=False),
                "success at the end %": iqm_ci(stats.aggregate(g["at_end"]), n=False),
                "forgetting F (points), IQM [CI]": iqm_ci(
                    stats.aggregate(g["forgetting"]), n=False
                ),
                "forward transfer FT, IQM [CI]": iqm_ci(
                    stats.aggregate(g["forward_transfer"].dropna()), 1.0, n=False, digits=2
                ),
                "seeds": len(g),
            }
        )
    return pd.DataFrame(rows)


def phase_matrix(results: Results) -> pd.DataFrame:
    """Mean success (%) per sequence, model and phase end (rows) and condition (columns):
    the test after each phase, on every condition of the sequence."""
    curves = success_curves(results)
    rows = []
    for _, cell in results.done.iterrows():
        phases = parse_phases(cell["phases"])
        if len(phases) < 2:
            continue
        ends = np.cumsum([s for _, s in phases])
        mine = curves[curves["cell_id"] == cell["cell_id"]]
        for index, end in enumerate(ends):
            at = mine[np.isclose(mine["seconds"], end)]
            trained = "+".join(phases[index][0])
            for _, r in at.iterrows():
                if r["condition"] not in cell["conditions"].split("+"):
                    continue
                rows.append(
                    {
                        "sequence": cell["experiment"],
                        "model": cell["model"],
                        "after phase": f"{index + 1} ({trained})",
                        "condition": r["condition"],
                        "success": r["success"],
                    }
                )
    if not rows:
        return pd.DataFrame()
    frame = pd.DataFrame(rows)
    table = frame.pivot_table(
        index=["sequence", "model", "after phase"],
        columns="condition",
        values="success",
        aggfunc="mean",
        sort=False,
    )
    return (100 * table).round(1).reset_index()


def forgetting_figure(results: Results):
    """Forgetting per skill (IQM and 95% CI over seeds), one bar per model, one panel per
    sequence."""
    t = skill_rows(results)
    sequences = list(dict.fromkeys(t["experiment"])) if not t.empty else []
    fig, axes = plt.subplots(
        1, max(len(sequences), 1), figsize=(4.4 * max(len(sequences), 1), 3.4), squeeze=False
    )
    for ax, sequence in zip(axes[0], sequences, strict=False):
        sub = t[t["experiment"] == sequence]
        x, ticks, labels = 0.0, [], []
        for (condition, model), g in sub.groupby(["condition", "model"], sort=False):
            colour = "tab:orange" if g["n_experts"].iloc[0] == 1 else "tab:blue"
            iqm_errorbar(ax, [x], [g["forgetting"]], bar={"color": colour})
            ticks.append(x)
            labels.append(f"{condition}\n{model}")
            x += 1
        ax.axhline(0, color="black", linewidth=0.6)
        ax.set_xticks(ticks, labels, fontsize=6)
        ax.set_ylabel("forgetting (points of success), IQM, 95% CI")
        ax.set_title(sequence, fontsize=9)
    fig.tight_layout()
    return fig
