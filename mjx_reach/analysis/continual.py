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
from scipy import stats as scipy_stats  # noqa: E402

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


def baseline_aucs(results: Results, model: dict, condition: str, seconds: float) -> np.ndarray:
    """``[seeds]`` AUC over ``[0, seconds]`` of the same model trained on ``condition``
    alone (a one-phase sequence or experiment of that condition): the baseline's seeds,
    which forward transfer's interval resamples (:func:`pooled_transfer_interval`)."""
    d = results.done
    keep = (d["conditions"] == condition) & (d["phases"].str.count(r"\|") == 0)
    # as long as the phase: its ability schedule is then the one a fresh start gets
    keep &= np.isclose(d["train_seconds"].astype(float), seconds)
    for key, value in model.items():
        keep &= d[key] == value
    ids = set(d.loc[keep, "cell_id"])
    if not ids:
        return np.array([])
    curves = success_curves(results)
    curves = curves[curves["cell_id"].isin(ids) & (curves["condition"] == condition)]
    aucs = [
        phase_auc(g["seconds"], g["success"], 0.0, seconds) for _, g in curves.groupby("cell_id")
    ]
    return np.array([a for a in aucs if np.isfinite(a)], np.float64)


def transfer_rows(results: Results) -> pd.DataFrame:
    """:func:`skill_rows` with the baseline AUC and the forward transfer of each row."""
    skills = skill_rows(results)
    if skills.empty:
        return skills
    cache: dict[tuple, np.ndarray] = {}
    baselines = []
    for _, row in skills.iterrows():
        key = (row["model"], row["condition"], row["phase_seconds"])
        if key not in cache:
            model = {k: row[k] for k in [*MODEL_KEYS, "model"]}
            cache[key] = baseline_aucs(results, model, row["condition"], row["phase_seconds"])
        baselines.append(cache[key])
    skills["baseline_auc"] = [float(np.mean(b)) if b.size else float("nan") for b in baselines]
    skills["baseline_aucs"] = [tuple(b) for b in baselines]  # the baseline's seeds
    skills["forward_transfer"] = [
        forward_transfer(a, b) for a, b in zip(skills["auc"], skills["baseline_auc"], strict=True)
    ]
    return skills


def transfer_of(rows: pd.DataFrame) -> stats.Aggregate:
    """Forward transfer of the rows of :func:`transfer_rows` (one model and skill, any
    seeds): the IQM of their FTs and its interval resampling the baseline's seeds as well
    as the rows' (:func:`pooled_transfer_interval`, one stratum per phase length)."""
    return stratified_transfer(rows, "phase_seconds")


def baseline_text(aucs) -> str:
    """A baseline's per-seed AUCs as one cell of a per-seed table: space-separated
    ``repr``s, which :func:`stored_baseline` reads back bit for bit."""
    return " ".join(repr(float(a)) for a in aucs)


def stored_baseline(cells: pd.Series) -> np.ndarray:
    """A stratum's baseline AUCs from its rows' ``baseline_aucs`` (each row of a stratum
    holds the same: a sequence, or :func:`baseline_text`'s text); empty without one."""
    present = cells.dropna()
    if present.empty:
        return np.array([], np.float64)
    first = present.iloc[0]
    if isinstance(first, str):
        return np.array(first.split(), np.float64)
    return np.asarray(first, np.float64)


def stratified_transfer(
    rows: pd.DataFrame, by: str | list[str], auc: str = "auc", baseline=None
) -> stats.Aggregate:
    """Forward transfer over the rows' seeds, one stratum per group of ``by`` (its rows'
    ``auc`` column against its baseline's seeds), by :func:`pooled_transfer_interval`.
    The baseline of a stratum is ``baseline(key)`` where given, else the rows' own
    ``baseline_aucs`` (:func:`stored_baseline`)."""
    strata = []
    for key, g in rows.groupby(by, sort=True):
        base = stored_baseline(g["baseline_aucs"]) if baseline is None else baseline(key)
        strata.append((g[auc].to_numpy(np.float64), base))
    return pooled_transfer_interval(strata)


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
                "forward transfer FT, IQM [CI]": iqm_ci(transfer_of(g), 1.0, n=False, digits=2),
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


# ------------------------------------------------------------------ forward transfer's interval
def pooled_transfer_interval(
    strata: list[tuple[np.ndarray, np.ndarray]],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> stats.Aggregate:
    """FT's IQM over the moved seeds of every stratum, and its percentile bootstrap
    interval resampling the moved seeds and each stratum's baseline seeds independently.

    A stratum is ``(moved AUCs, baseline AUCs)`` of one new handle: each moved seed's FT is
    ``(AUC - AUC_b) / (1 - AUC_b)`` with ``AUC_b`` the mean of its stratum's baseline
    seeds. Each resample draws as many moved seeds as there are, with replacement, from
    all of them together (a seed keeps its stratum), and in every stratum as many baseline
    seeds as it has (``scipy.stats.bootstrap``, unpaired samples); it recomputes each
    ``AUC_b`` and the FTs, and takes their IQM. The moved seeds are one pool because how
    many of them fall in each stratum is itself an outcome (the seeds of one recruitment
    class, spread over the deltas): resampled within their strata, the interval would hold
    those counts fixed and come out narrower than the one that holds the baselines fixed.
    The interval is the resamples' ``(1 - confidence) / 2`` and ``(1 + confidence) / 2``
    percentiles (``seed``: the same interval on every run). A resample whose ``AUC_b`` is
    1 leaves FT undefined and is left out; a stratum whose baseline mean is 1 (or that has
    no baseline seed) is left out altogether, as
    :func:`~mjx_reach.analysis.continual.forward_transfer` leaves its FT NaN. Fewer than two
    moved seeds: no interval (NaN), as :func:`mjx_reach.analysis.stats.bootstrap_ci`."""
    kept = []
    for moved, base in strata:
        moved, base = np.asarray(moved, np.float64), np.asarray(base, np.float64)
        moved, base = moved[np.isfinite(moved)], base[np.isfinite(base)]
        if moved.size and base.size and base.mean() < 1.0:
            kept.append((moved, base))
    if not kept:
        return stats.Aggregate(0, float("nan"), float("nan"), float("nan"), float("nan"))
    ft = np.concatenate([(m - b.mean()) / (1.0 - b.mean()) for m, b in kept])
    nan = float("nan")
    if ft.size < 2:
        return stats.Aggregate(int(ft.size), float(ft.mean()), stats.iqm(ft), nan, nan)
    moved_auc = np.concatenate([m for m, _ in kept])
    stratum_of = np.concatenate([np.full(m.size, k) for k, (m, _) in enumerate(kept)])
    bases = [b for _, b in kept]
    # scipy resamples samples of two or more values; one value resamples to itself
    varied = [k for k, b in enumerate(bases) if b.size >= 2]

    def resampled_iqm(seeds, *resampled_bases, axis=-1):
        drawn = list(bases)
        for k, b in zip(varied, resampled_bases, strict=True):
            drawn[k] = b
        shape = np.broadcast_shapes(seeds.shape[:-1], *(b.shape[:-1] for b in resampled_bases))
        # AUC_b of every stratum in every resample: [..., strata]
        means = np.stack([np.broadcast_to(b.mean(axis=axis), shape) for b in drawn], axis=-1)
        index = np.broadcast_to(seeds, (*shape, seeds.shape[-1])).astype(int)
        auc = moved_auc[index]
        b = np.take_along_axis(means, stratum_of[index], axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            values = np.where(b < 1.0, (auc - b) / (1.0 - b), np.nan)
        return stats.interquartile_mean(values, axis=axis)

    # the moved seeds are resampled as indices (each keeps its AUC and its stratum), every
    # baseline on its own (paired=False); the percentiles are taken here, over the
    # resamples whose every AUC_b is below 1
    result = scipy_stats.bootstrap(
        [np.arange(moved_auc.size, dtype=np.float64), *(bases[k] for k in varied)],
        resampled_iqm,
        n_resamples=n_resamples,
        method="percentile",
        paired=False,
        vectorized=True,
        random_state=np.random.default_rng(seed),
    )
    values = result.bootstrap_distribution
    values = values[np.isfinite(values)]
    low = high = nan
    if values.size >= 2:
        tail = 100 * (1 - confidence) / 2
        low, high = (float(v) for v in np.percentile(values, [tail, 100 - tail]))
    return stats.Aggregate(int(ft.size), float(ft.mean()), stats.iqm(ft), low, high)


def transfer_interval(
    moved_auc, baseline_auc, confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> stats.Aggregate:
    """FT's n, mean, IQM and the percentile bootstrap interval of its IQM, resampling the
    moved seeds (``moved_auc``) and the fresh baseline's seeds (``baseline_auc``, whose
    mean is ``AUC_b``) independently: :func:`pooled_transfer_interval` of one stratum.
    The interval that holds ``AUC_b`` fixed (``stats.aggregate`` of the FTs) is narrower,
    the more so the nearer ``AUC_b`` is to 1."""
    return pooled_transfer_interval([(moved_auc, baseline_auc)], confidence, n_resamples, seed)
