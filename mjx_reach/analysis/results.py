"""Loading a results directory for analysis (finished cells only), without JAX.

Every cell gets a ``model`` label: its number of experts and gating kind, its variant,
and the value of every parameter that differs between the sweep's cells (say ``4E rank
calibrated-20`` or ``2E rank rank_base=20``), so that tables and figures can group by
model whatever axes the sweep had. The parameters are the cells table's columns that are
not its config columns (the sweep writes every resolved parameter of a cell as a column;
the manifest holds the same values under ``resolved``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pandas as pd

from mjx_reach.sweep.store import ResultsError, read_manifest, read_table
from mjx_reach.world.geometry import CANONICAL_ANGLES, GeometryParams

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "mjx-reach-results"
NOT_PARAMETERS = frozenset(
    {
        "cell_id",
        "batch_id",
        "experiment",
        "conditions",
        "n_conditions",
        "n_experts",
        "gating",
        "variant",
        "named_model",
        "phases",
        "ability",
        "seed",
        "train_seconds",
        "window_steps",
        "status",
        "diverged_step",
        "model",
        "code_commit",
        "code_dirty",
        "code_digest",
        "checkpoint_code",
    }
)
"""The cells table's columns that are not model parameters (nor world settings)."""

MODEL_COLUMNS = ["experiment", "n_experts", "gating", "variant", "model"]
CONFIG_COLUMNS = ["cell_id", *MODEL_COLUMNS, "seed", "conditions", "n_conditions", "phases"]


def last_tests(evals: pd.DataFrame) -> pd.DataFrame:
    """The rows of each cell's last test (the final one, for a finished cell)."""
    if evals.empty:
        return evals
    last = evals.groupby("cell_id")["window"].transform("max")
    return evals[evals["window"] == last]


def parameter_names(manifest: dict) -> list[str] | None:
    """The model parameters of a sweep, from the data: the keys of a resolved cell's
    ``params`` in the manifest (None where the manifest has no resolved cells)."""
    resolved = (manifest or {}).get("resolved") or {}
    for config in resolved.values():
        return list(config.get("params", {}))
    return None


def parameter_columns(cells: pd.DataFrame, names: list[str] | None = None) -> list[str]:
    """The model parameters among the cells table's columns, in its order: ``names``
    (:func:`parameter_names`) where known, else every column that is not a config column
    or a world setting."""
    if names is not None:
        return [c for c in cells.columns if c in set(names)]
    return [c for c in cells.columns if c not in NOT_PARAMETERS and not c.startswith("world.")]


def pair_label(cells: pd.DataFrame, names: list[str] | None = None) -> pd.Series:
    """The model label without the gating kind (rank and softmax of one model share
    it): built from the columns, as :func:`model_labels` builds ``model``."""
    return model_labels(cells, gating=False, names=names)


def model_labels(
    cells: pd.DataFrame, gating: bool = True, names: list[str] | None = None
) -> pd.Series:
    """``"4E rank"`` plus the variant and every swept parameter (``name=value``) of each
    cell; parameters a variant sets are named by the variant."""
    swept = [
        name for name in parameter_columns(cells, names) if cells[name].nunique(dropna=False) > 1
    ]
    if (cells["variant"] != "").any():
        by_variant = cells.groupby("variant")
        swept = [n for n in swept if by_variant[n].nunique(dropna=False).max() > 1]

    def label(row) -> str:
        if row.get("named_model", False) is True:  # a [models] axis: the model's own name
            parts = [row["variant"]]
        else:
            parts = [f"{row['n_experts']}E {row['gating']}" if gating else f"{row['n_experts']}E"]
            if row["variant"]:
                parts.append(row["variant"])
        parts += [
            f"{n}={row[n]:g}" if isinstance(row[n], float) else f"{n}={row[n]}" for n in swept
        ]
        return " ".join(parts)

    return cells.apply(label, axis=1) if len(cells) else pd.Series(dtype=str)


@dataclasses.dataclass
class Results:
    """The tables of a results directory, restricted to finished (done) cells."""

    directory: Path
    manifest: dict
    cells: pd.DataFrame  # every planned cell, with status
    curves: pd.DataFrame
    evals: pd.DataFrame
    trajectories: pd.DataFrame
    knockouts: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)
    curve_numbers: dict = dataclasses.field(default_factory=dict)
    """Committed rows without curves: the numbers the reports read off the curves, per
    cell (``curve_numbers/NAME.parquet``, :mod:`mjx_reach.analysis.curve_numbers`)."""
    _curves_by_metric: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        cells = self.cells.copy()
        for column, default in (("variant", ""), ("phases", ""), ("ability", "run")):
            if column not in cells:  # results written before these columns existed
                cells[column] = default
        if "model" not in cells:
            cells["model"] = model_labels(cells, names=parameter_names(self.manifest))
        self.cells = cells

    @property
    def parameters(self) -> list[str]:
        """The model parameters among the cells table's columns (:func:`parameter_columns`
        with the manifest's names)."""
        return parameter_columns(self.cells, parameter_names(self.manifest))

    def pairs(self) -> pd.Series:
        """Per done cell (index cell_id): its model label without the gating kind."""
        done = self.done
        return pair_label(done, parameter_names(self.manifest)).set_axis(done["cell_id"])

    @property
    def done(self) -> pd.DataFrame:
        return self.cells[self.cells["status"] == "done"]

    @property
    def missing(self) -> pd.DataFrame:
        return self.cells[self.cells["status"] != "done"]

    def where(self, **columns) -> Results:
        """The same results restricted to the cells whose columns have these values."""
        keep = pd.Series(True, index=self.cells.index)
        for column, value in columns.items():
            keep &= self.cells[column] == value
        ids = set(self.cells.loc[keep, "cell_id"])

        def only(frame: pd.DataFrame) -> pd.DataFrame:
            return frame[frame["cell_id"].isin(ids)] if "cell_id" in frame else frame

        return Results(
            directory=self.directory,
            manifest=self.manifest,
            cells=self.cells[keep],
            curves=only(self.curves),
            evals=only(self.evals),
            trajectories=only(self.trajectories),
            knockouts=only(self.knockouts),
            curve_numbers={k: only(v) for k, v in self.curve_numbers.items()},
        )

    def final_eval(self, in_experiment: bool = True) -> pd.DataFrame:
        """The last test of every done cell, joined with its config columns."""
        ev = last_tests(self.evals)
        if ev.empty:
            return ev
        if in_experiment:
            ev = ev[ev["in_experiment"]]
        return ev.merge(self.done[CONFIG_COLUMNS], on="cell_id")

    def precomputed(self, name: str) -> pd.DataFrame | None:
        """The committed table ``name`` of :mod:`mjx_reach.analysis.curve_numbers`, where
        these results are committed rows (an export: the few curves they may keep, for a
        figure, are not those the numbers were computed from) or hold no curves (None
        otherwise)."""
        exported = self.manifest.get("exported_from") is not None
        if not exported and "metric" in self.curves and len(self.curves):
            return None
        table = self.curve_numbers.get(name)
        if table is None:
            return None
        return table[table["cell_id"].isin(set(self.done["cell_id"]))]

    def has_curves(self, prefix: str) -> bool:
        """Whether any curve's metric starts with ``prefix`` (committed rows keep few)."""
        return "metric" in self.curves and bool(self.curves["metric"].str.startswith(prefix).any())

    def curve(self, metric: str) -> pd.DataFrame:
        """[window x cell] wide table of one metric, with the step as index (computed once
        per metric)."""
        if metric not in self._curves_by_metric:
            if "metric" not in self.curves:  # committed rows without curves (an export)
                return pd.DataFrame(index=pd.Index([], name="step"))
            c = self.curves[self.curves["metric"] == metric]
            c = c[c["cell_id"].isin(self.done["cell_id"])]
            self._curves_by_metric[metric] = c.pivot(
                index="step", columns="cell_id", values="value"
            ).sort_index()
        return self._curves_by_metric[metric]

    @property
    def control_period(self) -> float:
        return float(self.manifest["spec"]["world"]["control_period"])

    @property
    def window_seconds(self) -> float:
        return float(self.manifest["spec"]["window_steps"]) * self.control_period


def _error(message: str) -> Exception:
    return ResultsError(message)


CURVE_NUMBERS = "curve_numbers"
"""The subdirectory of committed rows that holds :mod:`mjx_reach.analysis.curve_numbers`."""


def load_results(directory: str | Path) -> Results:
    """Read a results directory; ``ResultsError`` if missing or foreign."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    cells = read_table(directory, "cells")
    if cells.empty:
        raise _error(f"{directory}: no cells table yet")
    done_ids = set(cells.loc[cells["status"] == "done", "cell_id"])

    def finished(name: str) -> pd.DataFrame:
        frame = read_table(directory, name)
        return frame[frame["cell_id"].isin(done_ids)] if not frame.empty else frame

    return Results(
        directory=directory,
        manifest=manifest,
        cells=cells,
        curves=read_table(directory, "curves"),
        evals=finished("eval"),
        trajectories=read_table(directory, "trajectories"),
        knockouts=finished("knockouts"),
        curve_numbers={
            p.stem: pd.read_parquet(p)
            for p in sorted((directory / CURVE_NUMBERS).glob("*.parquet"))
        },
    )


def condition_angles(row: pd.Series) -> dict[str, float]:
    """``{condition: angle}`` of a cell's world (the paper's three and its own, at the
    angles its variant gives them), from its row of cells.parquet."""
    extra = row.get("world.extra_conditions", "[]")
    extra = json.loads(extra) if isinstance(extra, str) and extra else []
    return {**CANONICAL_ANGLES, **{name: float(angle) for name, angle in extra}}


def cell_geometry(row: pd.Series) -> GeometryParams:
    """A cell's geometry from its row of cells.parquet (defaults where a column is absent)."""
    default = GeometryParams()
    return GeometryParams(*(float(row.get(f, getattr(default, f))) for f in GeometryParams._fields))


def condition_order(names) -> list[str]:
    """The distinct condition names of ``names`` in the world's order: the paper's three
    (left, centre, right), then the sweep's own in order of appearance."""
    seen = list(dict.fromkeys(names))
    return [c for c in CANONICAL_ANGLES if c in seen] + [
        c for c in seen if c not in CANONICAL_ANGLES
    ]
