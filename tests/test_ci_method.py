"""The package's bootstrap intervals against rliable's (issue 30).

rliable (Agarwal et al. 2021, the field's standard) gives the percentile interval of a
stratified bootstrap over runs: with one task, an IID resample of the seeds, the IQM of
each resample, and the 2.5% and 97.5% quantiles of those IQMs (``arch.bootstrap``). The
package's default (:data:`stats.CI_METHOD`, ``scipy.stats.bootstrap``'s "percentile") is
the same estimator, so the two agree up to Monte Carlo noise; BCa, kept as an option,
pulls the low end up to the estimate where seeds pile up at the ceiling.

Tolerance. An endpoint of a percentile interval is a quantile of the bootstrap
distribution, estimated from N resamples with a rank error of about
sqrt(0.025 * 0.975 / N): 0.11% at N = 20,000, 0.16% at 10,000. So agreement is judged in
rank: rliable's low end must lie between the package's 2% and 3% quantiles (the low ends
of its 96% and 94% intervals), its high end between the 97% and 98% quantiles, give or
take one step of the IQM's grid (1/512 for 16 seeds of 64 starts: 0.25 percentage points
allowed). A +-0.5% rank margin is ~3 standard errors of both estimates together. In value
terms this is within 1 point where the bootstrap distribution is smooth, and the hand
cells also check that directly; but the IQM of 16 seeds takes few values in the tails, and
some committed cells have a gap at the 2.5% quantile (annealed softmax, three handles,
left: 63.9 at 2.5% and 69.9 at 3%), where any two estimates may fall either side of it.

rliable 1.2.0 (the latest) requires arch < 8, and arch 7 decorates its own functions at
import with pandas' private ``deprecate_kwarg(old, new)``, which pandas 3 turned into
``deprecate_kwarg(klass, old, new)`` (arch 8 vendors its own, but renamed the
``random_state`` keyword that rliable 1.2 passes). The import below supplies the warning
class for that one call when pandas has the new signature; nothing else is changed.
rliable lives in the ``stats-check`` extra, which ``make test-integration`` (CI's second
tier) installs and then requires (``MJX_REACH_REQUIRE_RLIABLE=1``: a missing or broken
rliable fails there instead of skipping, so this file cannot go unrun unnoticed); without
the extra, ``make test`` skips it.
"""

import importlib
import inspect
import os
from pathlib import Path
from unittest import mock

import numpy as np
import pandas as pd
import pandas.util._decorators as pandas_decorators
import pytest

from mjx_reach.analysis import stats

pytestmark = pytest.mark.integration


def _deprecate_kwarg_for_arch_7(*args, **kwargs):
    if args and isinstance(args[0], str):  # arch 7's (old, new): pandas 3 wants a class first
        args = (FutureWarning, *args)
    return _pandas_deprecate_kwarg(*args, **kwargs)


_pandas_deprecate_kwarg = pandas_decorators.deprecate_kwarg
_NEW_SIGNATURE = next(iter(inspect.signature(_pandas_deprecate_kwarg).parameters)) == "klass"
with mock.patch.object(
    pandas_decorators,
    "deprecate_kwarg",
    _deprecate_kwarg_for_arch_7 if _NEW_SIGNATURE else _pandas_deprecate_kwarg,
):
    if os.environ.get("MJX_REACH_REQUIRE_RLIABLE") == "1":
        library = importlib.import_module("rliable.library")
        metrics = importlib.import_module("rliable.metrics")
    else:
        library = pytest.importorskip("rliable.library")
        metrics = pytest.importorskip("rliable.metrics")

REPO = Path(__file__).resolve().parents[1]
GATING_ZOO = REPO / "docs" / "results" / "gating_zoo"
N = 20_000  # the package's resamples
GRID = 0.25 / 100  # one step of the IQM of 16 seeds of 64 starts (1/512), rounded up

# The two cells, 16 seeds each, as successes of 64 starts (18.8% = 12/64, ...).
CEILING = np.array([12, 22, 61, 61] + [62] * 12) / 64  # 18.8, 34.4, 95.3 x2, 96.9 x12
SPREAD = np.array([4, 5, 26, 31] + [60] * 4 + [61] * 3 + [62] * 5) / 64


def rliable_ci(values, reps: int = N, seed: int = 0) -> np.ndarray:
    """rliable's 95% percentile interval of the IQM over seeds (one task). Its stratified
    bootstrap draws indices from NumPy's global generator whatever ``random_state`` says,
    so that is seeded here and put back afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        _, ci = library.get_interval_estimates(
            {"x": np.asarray(values, np.float64)[:, None]},
            lambda scores: np.array([metrics.aggregate_iqm(scores)]),
            reps=reps,
        )
    finally:
        np.random.set_state(state)
    return ci["x"][:, 0]


def ci(values, confidence=0.95, method=stats.CI_METHOD) -> np.ndarray:
    low_high = stats.bootstrap_ci(
        values, stats.interquartile_mean, confidence, n_resamples=N, method=method
    )
    return np.array(low_high)


def assert_within_noise(values, reference):
    """``reference``'s ends lie between the package's 2% and 3% (97% and 98%) bootstrap
    quantiles, give or take one grid step: the rank tolerance of the module docstring."""
    wide, narrow = ci(values, 0.96), ci(values, 0.94)
    low, high = reference
    assert wide[0] - GRID <= low <= narrow[0] + GRID, (low, wide[0], narrow[0])
    assert narrow[1] - GRID <= high <= wide[1] + GRID, (high, narrow[1], wide[1])


@pytest.mark.parametrize(
    "values,bca,bca_tolerance",
    [(CEILING, [0.965, 0.969], 0.002), (SPREAD, [0.752, 0.963], 0.01)],
    ids=["twelve-at-the-ceiling", "spread"],
)
def test_the_default_is_rliables_interval_and_bca_the_narrow_one(values, bca, bca_tolerance):
    """The issue's cells: the default interval is rliable's to 1 point at each end (and
    within the rank tolerance); BCa's is the narrow one the issue names, [96.5, 96.9] to
    0.2 points and [75.2, 96.3] to 1 (its low end moves by ~0.8 points with the resamples'
    seed there), its low end 3 or more points above rliable's."""
    ours, theirs = ci(values), rliable_ci(values)
    assert ours == pytest.approx(theirs, abs=0.01)
    assert_within_noise(values, theirs)
    narrow = ci(values, method="BCa")
    assert narrow == pytest.approx(bca, abs=bca_tolerance)
    assert narrow[0] > theirs[0] + 0.03
    assert stats.aggregate(values).ci_low < stats.aggregate(values, method="BCa").ci_low


@pytest.fixture(scope="module")
def final_success() -> pd.DataFrame:
    """Per-seed final success of the gating study, in each cell's own conditions, from its
    committed per-seed rows."""
    from mjx_reach.analysis.results import load_results

    return load_results(GATING_ZOO / "data" / "gating_zoo").final_eval()


@pytest.mark.parametrize(
    "model,experiment,condition,ceiling",
    [
        ("softmax", "two", "right", True),  # BCa 77.5, percentile 72.3
        ("rank_b20", "two", "right", True),  # BCa 77.5, percentile 73.4
        ("annealed_softmax", "three", "left", True),  # a gap at the 2.5% quantile
        ("rank_b6", "three", "centre", False),  # mid-range: BCa and percentile close
    ],
)
def test_committed_cells_agree_with_rliable(final_success, model, experiment, condition, ceiling):
    """docs/results/gating_zoo: the default interval of the IQM over 16 seeds lies within
    the rank tolerance of rliable's (10,000 reps here, to keep the file quick); where
    seeds pile up at the ceiling, BCa's low end lies above that tolerance."""
    g = final_success[
        (final_success["variant"] == model)
        & (final_success["experiment"] == experiment)
        & (final_success["condition"] == condition)
    ]
    values = g.sort_values("seed")["success"].to_numpy()
    assert values.size == 16
    theirs = rliable_ci(values, reps=10_000)
    assert_within_noise(values, theirs)
    if ceiling:
        assert ci(values, method="BCa")[0] > ci(values, 0.94)[0] + GRID
