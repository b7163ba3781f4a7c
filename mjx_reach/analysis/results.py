"""Loading a results directory for analysis (finished cells only)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from mjx_reach.sweep import store

MODEL_COLUMNS = ["experiment", "n_experts", "gating"]


@dataclasses.dataclass
class Results:
    """The tables of a results directory, restricted to finished (done) cells."""

    directory: Path
    manifest: dict
    cells: pd.DataFrame  # every planned cell, with status
    curves: pd.DataFrame
    evals: pd.DataFrame
    trajectories: pd.DataFrame

    @property
    def done(self) -> pd.DataFrame:
        return self.cells[self.cells["status"] == "done"]

    @property
    def missing(self) -> pd.DataFrame:
        return self.cells[self.cells["status"] != "done"]

    def final_eval(self, in_experiment: bool = True) -> pd.DataFrame:
        """The last evaluation of every done cell, joined with its config columns."""
        ev = self.evals
        if ev.empty:
            return ev
        last = ev.groupby("cell_id")["window"].transform("max")
        ev = ev[ev["window"] == last]
        if in_experiment:
            ev = ev[ev["in_experiment"]]
        columns = ["cell_id", *MODEL_COLUMNS, "seed", "conditions", "n_conditions"]
        return ev.merge(self.done[columns], on="cell_id")

    def curve(self, metric: str) -> pd.DataFrame:
        """[window x cell] wide table of one metric, with the step as index."""
        c = self.curves[self.curves["metric"] == metric]
        c = c[c["cell_id"].isin(self.done["cell_id"])]
        return c.pivot(index="step", columns="cell_id", values="value").sort_index()

    @property
    def control_period(self) -> float:
        return float(self.manifest["spec"]["world"]["control_period"])


def load_results(directory: str | Path) -> Results:
    """Read a results directory; :class:`store.ResultsError` if missing or foreign."""
    directory = Path(directory)
    manifest = store.read_manifest(directory)
    cells = store.read_table(directory, "cells")
    if cells.empty:
        raise store.ResultsError(f"{directory}: no cells table yet")
    done_ids = set(cells.loc[cells["status"] == "done", "cell_id"])
    evals = store.read_table(directory, "eval")
    if not evals.empty:
        evals = evals[evals["cell_id"].isin(done_ids)]
    return Results(
        directory=directory,
        manifest=manifest,
        cells=cells,
        curves=store.read_table(directory, "curves"),
        evals=evals,
        trajectories=store.read_table(directory, "trajectories"),
    )
