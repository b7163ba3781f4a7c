"""The numbers the reports read off the training curves, per cell, committed in place of
the curves (issue 30).

A report's tables need the curves (``curves.parquet``: every log window's handle touches,
steps and mean gates) in five places: the learning speed of the ablation table
(:func:`mjx_reach.analysis.figures.learning_speed`), the early handle touches and the early
actor allocation of the claims (:func:`mjx_reach.analysis.claims.early_handle_touches`,
:func:`~mjx_reach.analysis.claims.early_actor_allocation`), the allocation's stability
over the last half (:func:`mjx_reach.analysis.allocation.allocation_stability`) and its
timeline (:func:`~mjx_reach.analysis.allocation.allocation_timeline`). The curves of every
committed study would take tens of megabytes; these numbers take a few kilobytes. So the
committed per-seed rows (``mjx-reach export``) hold these tables under
``curve_numbers/``, computed by the very functions above from the full results, and those
functions return them (``Results.precomputed``) where the results they are given hold no
curves. A report built from the committed rows then writes the same tables as one built
from the results (``tests/test_curve_numbers.py``); only the figures drawn from curves are
left out.
"""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from mjx_reach.analysis import allocation, claims, figures
from mjx_reach.analysis.results import CURVE_NUMBERS, Results, load_results
from mjx_reach.core.atomic import atomic_write_parquet
from mjx_reach.core.names import NETWORKS

GATE_METRIC = re.compile(r"^(?P<net>\w+)_gate/(?P<condition>[^/]+)/0$")


def gate_conditions(results: Results) -> dict[str, list[str]]:
    """``{cell_id: [condition, ...]}``: the conditions each cell logged actor gates of."""
    curves = results.curves
    if "metric" not in curves or curves.empty:
        return {}
    firsts = curves[curves["metric"].str.endswith("/0") & curves["metric"].str.contains("_gate/")]
    pairs = firsts[["cell_id", "metric"]].drop_duplicates()
    out: dict[str, list[str]] = {}
    for cell_id, metric in zip(pairs["cell_id"], pairs["metric"], strict=True):
        m = GATE_METRIC.match(metric)
        if m and m["net"] == "actor" and m["condition"] not in out.setdefault(cell_id, []):
            out[cell_id].append(m["condition"])
    return out


def compute(results: Results) -> dict[str, pd.DataFrame]:
    """Every table of the module from ``results``' curves (empty dict without curves)."""
    if not results.has_curves(""):
        return {}
    done = results.done
    ids = list(done["cell_id"])
    out: dict[str, pd.DataFrame] = {}
    if results.has_curves("handle_touches"):
        speed = figures.learning_speed(results)
        out["learning_speed"] = pd.DataFrame({"cell_id": list(speed.index), "value": speed.values})
        early = claims.early_handle_touches(results, ids)
        out["early_touches"] = pd.DataFrame({"cell_id": list(early.index), "value": early.values})
    conditions = gate_conditions(results)
    if conditions:
        stability, allocation_rows = [], []
        for cell_id, mine in conditions.items():
            for net in NETWORKS:
                stability.append(allocation.allocation_stability(results, [cell_id], mine, net))
            early = claims.early_actor_allocation(results, [cell_id], mine)
            for condition in mine:
                allocation_rows.append(
                    {
                        "cell_id": cell_id,
                        "condition": condition,
                        "top": int(early.iloc[0][condition]),
                    }
                )
        out["stability"] = pd.concat(stability, ignore_index=True)
        out["early_allocation"] = pd.DataFrame(allocation_rows)
        timelines = [
            allocation.allocation_timeline(results, e).assign(experiment=e)
            for e in done["experiment"].unique()
        ]
        timelines = [t for t in timelines if not t.empty]
        if timelines:
            out["timeline"] = pd.concat(timelines, ignore_index=True)
    return out


def write(results_dir: str | Path, out: str | Path) -> dict[str, int]:
    """:func:`compute` of a results directory into ``out/curve_numbers/`` (rows per table);
    stale tables of an earlier export are replaced."""
    tables = compute(load_results(results_dir))
    directory = Path(out) / CURVE_NUMBERS
    directory.mkdir(parents=True, exist_ok=True)
    for old in directory.glob("*.parquet"):
        if old.stem not in tables:
            old.unlink()
    for name, frame in tables.items():
        atomic_write_parquet(directory / f"{name}.parquet", frame, compression="zstd")
    return {name: len(frame) for name, frame in tables.items()}
