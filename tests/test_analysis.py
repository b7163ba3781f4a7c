"""The analysis of studies on small hand-made tables: forgetting and forward transfer,
the readings table and its criterion, knock-outs, experts in use."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_reach.analysis import capacity, continual, knockouts, readings, stats
from mjx_reach.analysis.results import Results

MANIFEST = {"spec": {"world": {"control_period": 0.05}, "window_steps": 1000}}  # 50 s windows


def _cell(cell_id, experiment, conditions, seed, n_experts=4, gating="rank", **extra):
    row = {
        "cell_id": cell_id,
        "experiment": experiment,
        "conditions": conditions,
        "n_conditions": conditions.count("+") + 1,
        "n_experts": n_experts,
        "gating": gating,
        "seed": seed,
        "status": "done",
        "variant": "",
        "phases": "",
        "ability": "run",
        "noise_reading": "calibrated",
        "noise_max": 10.0,
        "rank_base": 6.0,
        "train_seconds": 200.0,
    }
    row.update(extra)
    return row


def _test(cell_id, window, condition, success, actor=0, critic=0, n_experts=4, **extra):
    gates = list(np.eye(n_experts)[actor] * 0.834)
    row = {
        "cell_id": cell_id,
        "window": window,
        "condition": condition,
        "in_experiment": True,
        "success": success,
        "actor_expert": actor,
        "critic_expert": critic,
        "actor_gates": gates,
        "critic_gates": list(np.eye(n_experts)[critic] * 0.834),
    }
    row.update(extra)
    return row


def _results(cells, evals, knockout_rows=()):
    return Results(
        directory=Path("."),
        manifest=MANIFEST,
        cells=pd.DataFrame(cells),
        curves=pd.DataFrame(columns=["cell_id", "window", "step", "metric", "value"]),
        evals=pd.DataFrame(evals),
        trajectories=pd.DataFrame(),
        knockouts=pd.DataFrame(list(knockout_rows)),
    )


# ------------------------------------------------------------------ continual learning
def test_phase_auc_and_transfer_by_hand():
    # 0 -> 0.4 -> 0.8 over 0, 50, 100 s: (0.2 * 50 + 0.6 * 50) / 100 = 0.4
    assert continual.phase_auc([0, 50, 100, 150], [0, 0.4, 0.8, 0.2], 0, 100) == pytest.approx(0.4)
    assert np.isnan(continual.phase_auc([0], [1.0], 0, 100))
    assert continual.forward_transfer(0.5, 0.325) == pytest.approx(0.175 / 0.675)
    assert np.isnan(continual.forward_transfer(0.9, 1.0))
    assert continual.forgetting(0.8, 0.5) == pytest.approx(0.3)
    assert continual.parse_phases("left:4000|right+centre:2000") == [
        (("left",), 4000.0),
        (("right", "centre"), 2000.0),
    ]


def test_forgetting_and_transfer_on_a_small_table():
    """A left-then-right sequence (100 s each, tests every 50 s) and the right handle
    trained alone for 100 s (two seeds): F_left = 0.8 - 0.5 = 0.3, F_right = 0; AUC_right
    over [100, 200] = (0.3 * 50 + 0.7 * 50) / 100 = 0.5; the baselines' AUCs are 0.25 and
    0.4 (mean 0.325), so FT_right = (0.5 - 0.325) / 0.675 = 0.259; no left baseline: FT_left
    is undefined."""
    cells = [
        _cell("s", "left-then-right", "left+right", 0, phases="left:100|right:100"),
        _cell("b0", "right-alone", "right", 0, phases="right:100", train_seconds=100.0),
        _cell("b1", "right-alone", "right", 1, phases="right:100", train_seconds=100.0),
        # the right handle alone for longer is no baseline for a 100 s phase
        _cell("long", "right-long", "right", 2, phases="right:200", train_seconds=200.0),
    ]
    left = [0.0, 0.4, 0.8, 0.6, 0.5]
    right = [0.0, 0.0, 0.1, 0.5, 0.9]
    evals = [_test("s", w, "left", p) for w, p in enumerate(left)]
    evals += [_test("s", w, "right", p) for w, p in enumerate(right)]
    evals += [_test("b0", w, "right", p) for w, p in enumerate([0.0, 0.2, 0.6])]
    evals += [_test("b1", w, "right", p) for w, p in enumerate([0.0, 0.4, 0.8])]
    evals += [_test("long", w, "right", 1.0) for w in range(5)]
    rows = continual.transfer_rows(_results(cells, evals)).set_index("condition")
    assert rows.loc["left", "forgetting"] == pytest.approx(0.3)
    assert rows.loc["right", "forgetting"] == pytest.approx(0.0)
    assert rows.loc["left", "auc"] == pytest.approx(0.4)
    assert rows.loc["right", "auc"] == pytest.approx(0.5)
    assert rows.loc["right", "baseline_auc"] == pytest.approx(0.325)
    assert rows.loc["right", "forward_transfer"] == pytest.approx(0.175 / 0.675)
    assert np.isnan(rows.loc["left", "forward_transfer"])
    matrix = continual.phase_matrix(_results(cells, evals)).set_index("after phase")
    assert matrix.loc["1 (left)", "left"] == 80.0 and matrix.loc["2 (right)", "right"] == 90.0
    table = continual.continual_table(_results(cells, evals))
    assert list(table["skill"]) == ["left", "right"]
    assert table.iloc[0]["forgetting F (points), IQM [CI]"] == "30.0"  # one seed: no CI


# ------------------------------------------------------------------ readings
def _two_handle_variant(variant, noise_max, both_good: bool):
    """Two seeds of 4E and 1E on two handles under one variant."""
    cells, evals = [], []
    for seed in (0, 1):
        for n_experts in (1, 4):
            cid = f"{variant}{n_experts}{seed}"
            cells.append(
                _cell(
                    cid, "two", "left+right", seed, n_experts, variant=variant, noise_max=noise_max
                )
            )
            good = both_good and n_experts == 4
            for c, condition in enumerate(("left", "right")):
                expert = c if good else 0
                success = 0.95 if good else (0.9 if condition == "right" else 0.3)
                evals.append(_test(cid, 3, condition, success, expert, expert, n_experts))
    return cells, evals


def test_readings_table_and_its_criterion():
    """Variant 'a' (N^max 20) has both handles >= 85% with separate actor experts in 2/2
    seeds, 'b' and 'c' in 0/2; 'b' and 'c' tie on every claim, and 'c' keeps N^max = 10:
    the ranking is a, c, b."""
    cells, evals = [], []
    for variant, noise_max, good in (("a", 20.0, True), ("b", 15.0, False), ("c", 10.0, False)):
        c, e = _two_handle_variant(variant, noise_max, good)
        cells += c
        evals += e
    table = readings.readings_table(_results(cells, evals)).set_index("variant")
    assert table.loc["a", "two 4E both >= 85%"] == "100% +"
    assert table.loc["b", "two 4E both >= 85%"] == "0% -"
    assert table.loc["a", "two 4E actors differ"] == "100% +"
    assert table.loc["a", "two 1E <= 50% on one"] == "100% +"
    # 'b': right >= 85% (IQM 0.9) and "1E <= 50% on one handle" hold, five others do not
    assert table.loc["a", "claims held"] == "7/7" and table.loc["b", "claims held"] == "2/7"
    ranked = readings.choose_reading(table.reset_index())
    assert list(ranked["variant"]) == ["a", "c", "b"]


# ------------------------------------------------------------------ knock-outs, capacity
def test_knockout_fraction_kept_by_hand():
    """Rank keeps 0.5 / 1.0 and 0.3 / 0.6 of the intact success (0.5 each), softmax 0
    and 0.2 / 0.8 = 0.25: P(rank keeps more) = 1; a seed with intact success 0 is left out."""
    cells = [_cell(f"r{s}", "one", "right", s) for s in (0, 1)]
    cells += [_cell(f"s{s}", "one", "right", s, gating="softmax") for s in (0, 1, 2)]
    rows = []
    for cid, intact, knocked in (
        ("r0", 1.0, 0.5),
        ("r1", 0.6, 0.3),
        ("s0", 0.8, 0.0),
        ("s1", 0.8, 0.2),
        ("s2", 0.0, 0.0),
    ):
        rows.append(
            {
                "cell_id": cid,
                "condition": "right",
                "in_experiment": True,
                "network": "actor",
                "removed_actor_expert": 0,
                "removed_critic_expert": -1,
                "intact_success": intact,
                "success": knocked,
            }
        )
    results = _results(cells, [], rows)
    frame = knockouts.knockout_frame(results).set_index("cell_id")
    assert frame.loc["r0", "kept"] == pytest.approx(0.5) and np.isnan(frame.loc["s2", "kept"])
    table = knockouts.knockout_table(results).set_index("model")
    assert table.loc["4E rank", "kept, IQM [CI]"].startswith("0.5")
    assert table.loc["4E rank", "P(rank keeps more than softmax)"] == "1.00"


def test_experts_in_use_and_effective_number():
    assert capacity.effective_experts([1.0, 0.0, 0.0]) == pytest.approx(1.0)
    assert capacity.effective_experts([0.5, 0.5]) == pytest.approx(2.0)
    rank6 = np.array([36, 6, 1, 1 / 6]) / (36 + 6 + 1 + 1 / 6)
    assert capacity.effective_experts(rank6) == pytest.approx(1.706, abs=0.001)
    cells = [
        _cell("x", "three", "left+centre+right", 0),
        _cell("y", "three", "left+centre+right", 1),
    ]
    evals = [
        _test("x", 3, "left", 0.9, actor=1),
        _test("x", 3, "centre", 0.8, actor=1),
        _test("x", 3, "right", 0.7, actor=2),
        _test("y", 3, "left", 0.9, actor=0),
        _test("y", 3, "centre", 0.9, actor=0),
        _test("y", 3, "right", 0.9, actor=0),
    ]
    seeds = capacity.per_seed(_results(cells, evals)).set_index("cell_id")
    assert (
        seeds.loc["x", "actor experts in use"] == 2 and seeds.loc["y", "actor experts in use"] == 1
    )
    assert seeds.loc["x", "worst"] == pytest.approx(0.7)


def test_initial_allocation_is_the_untrained_agents(world):
    """The step-0 top actor expert per handle recomputed from the seed equals the one of
    the agent that training initialises (same key split as ``Trainer.init``)."""
    import jax

    from mjx_reach.analysis.allocation import initial_allocation
    from mjx_reach.training.train import Params, TrainConfig, Trainer, experiment_mask

    trainer = Trainer(TrainConfig(train_seconds=1.0), world)
    cells = pd.DataFrame([_cell(f"c{s}", "three", "left+centre+right", s) for s in range(6)])
    got = initial_allocation(cells, world)
    for seed in range(6):
        carry = trainer.init(jax.random.key(seed), Params(), experiment_mask(["left"]))
        for c, condition in enumerate(("left", "centre", "right")):
            state = world.reset_to(Params().world, world.test_grid(c)[0], c)
            gaze = trainer.observe(Params(), state).gaze
            top = int(np.argmax(np.asarray(carry.agent.actor_gate_weights @ gaze)))
            assert got.loc[f"c{seed}", condition] == top


def test_allocation_timeline_by_hand():
    """Two handles, 2 experts, 4 windows: left's top expert is 0, 0, 1, 1 and right's 1,
    0, 0, 0 window by window: they share a top expert only in window 1 (1/4 of the time,
    first shared window 1); the allocation last changes entering window 2; the final test
    keeps them apart."""
    from mjx_reach.analysis.allocation import allocation_timeline

    cells = [_cell("x", "two", "left+right", 0, n_experts=2)]
    left = [(0.9, 0.1), (0.8, 0.2), (0.3, 0.7), (0.2, 0.8)]
    right = [(0.2, 0.8), (0.6, 0.4), (0.7, 0.3), (0.9, 0.1)]
    curves = []
    for condition, gates in (("left", left), ("right", right)):
        for w, pair in enumerate(gates):
            for k, g in enumerate(pair):
                curves.append(("x", w, (w + 1) * 1000, f"actor_gate/{condition}/{k}", g))
    results = _results(
        cells,
        [_test("x", 4, "left", 0.9, 1, 0, 2), _test("x", 4, "right", 0.9, 0, 0, 2)],
    )
    results.curves = pd.DataFrame(curves, columns=["cell_id", "window", "step", "metric", "value"])
    row = allocation_timeline(results).iloc[0]
    assert row["windows_shared"] == pytest.approx(0.25)
    assert row["first_shared_window"] == 1 and row["last_change_window"] == 2
    assert bool(row["apart_at_end"])


def test_capacity_figure_plots_against_what_the_sweep_varies():
    """E varies: x is E, one line per b; only b varies (at E = 4): x is b on a log axis."""

    def study(pairs):
        cells, evals = [], []
        for i, (n_experts, b) in enumerate(pairs):
            cid = f"c{i}"
            cells.append(_cell(cid, "two", "left+right", 0, n_experts=n_experts, rank_base=b))
            for c, success in (("left", 0.5), ("right", 0.25 * (i + 1))):
                evals.append(_test(cid, 3, c, success, actor=0, n_experts=n_experts))
        return _results(cells, evals)

    by_experts = study([(1, 6.0), (2, 6.0), (4, 6.0)])
    by_base = study([(4, 2.0), (4, 6.0), (4, 20.0)])
    assert capacity.swept_axis(by_experts) == "n_experts"
    assert capacity.swept_axis(by_base) == "rank_base"
    ax = capacity.capacity_figure(by_base).axes[0]
    (line,) = ax.get_lines()[:1]
    assert list(line.get_xdata()) == [2.0, 6.0, 20.0] and ax.get_xscale() == "log"
    # worst handle per b: min(0.5, 0.25), min(0.5, 0.5), min(0.5, 0.75) -> 25, 50, 50 %
    assert list(line.get_ydata()) == [25.0, 50.0, 50.0]
    ax = capacity.capacity_figure(by_experts).axes[0]
    assert list(ax.get_lines()[0].get_xdata()) == [1.0, 2.0, 4.0]


# ------------------------------------------------------------------ issue 22
def test_wilson_interval_of_k_of_n():
    """8 of 32: Wilson 95% [13.3, 42.1] % (scipy's binomtest); 0 of n starts at 0."""
    from mjx_reach.analysis import stats

    p = stats.proportion_of(8, 32)
    assert (p.k, p.n, p.fraction) == (8, 32, 0.25)
    assert p.ci_low == pytest.approx(0.1325, abs=1e-4) and p.ci_high == pytest.approx(
        0.4211, abs=1e-4
    )
    assert stats.proportion([False] * 5).ci_low == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(stats.proportion([]).fraction)


def test_tolerance_intervals_by_order_statistics():
    """90% of seeds with 95% confidence: two-sided needs n >= 46 (the extremes), one-sided
    n >= 29; at n = 32 the one-sided bound is the smallest seed (1 - 0.9^32 = 0.966); at
    n = 100 the two-sided interval drops one seed at each end (confidence 0.992; dropping
    two gives Beta(95, 6).sf(0.9) < 0.95)."""
    from scipy import stats as sp

    from mjx_reach.analysis import stats

    assert stats.smallest_n() == 46 and stats.smallest_n(two_sided=False) == 29
    x = np.arange(32.0)[::-1]
    assert stats.tolerance_interval(x) is None
    one = stats.tolerance_interval(x, two_sided=False)
    assert (one.low, one.r, one.s) == (0.0, 1, 0) and one.confidence == pytest.approx(1 - 0.9**32)
    hundred = stats.tolerance_interval(np.arange(100.0))
    assert (hundred.low, hundred.high, hundred.r, hundred.s) == (1.0, 98.0, 2, 2)
    assert sp.beta.sf(0.9, 100 - 6 + 1, 6) < 0.95 <= hundred.confidence
    assert stats.tolerance_interval(np.arange(20.0), two_sided=False) is None


def _gate_curves(results, cell_id, condition, by_window):
    """Curves rows of rank gates (b = 6): ``by_window`` = the expert order per window."""
    raw = 6.0 ** -np.arange(4.0)
    rows = []
    for w, order in enumerate(by_window):
        g = np.zeros(4)
        g[list(order)] = raw / raw.sum()
        for k in range(4):
            for net in ("actor", "critic"):
                rows.append((cell_id, w, (w + 1) * 1000, f"{net}_gate/{condition}/{k}", g[k]))
        if condition == "left":
            rows.append((cell_id, w, (w + 1) * 1000, "steps", (w + 1) * 1000.0))
    return rows


def test_gate_curves_ranked_per_seed_and_shared_tops():
    """Two seeds whose experts are labelled differently but behave alike: seed x ends
    with expert 2 on top, seed y with expert 0. Ranked by each seed's final gates, the
    two seeds' curves are the same (top at the end: 0.834 in every window), which
    averaging by label would not give."""
    from mjx_reach.analysis import allocation, figures

    cells = [_cell("x", "two", "left+right", 0), _cell("y", "two", "left+right", 1)]
    curves = []
    curves += _gate_curves(None, "x", "left", [(2, 1, 0, 3)] * 4)
    curves += _gate_curves(
        None, "x", "right", [(2, 1, 0, 3), (1, 2, 0, 3), (1, 2, 0, 3), (1, 2, 0, 3)]
    )
    curves += _gate_curves(None, "y", "left", [(0, 3, 1, 2)] * 4)
    curves += _gate_curves(None, "y", "right", [(0, 3, 1, 2)] * 4)
    results = _results(cells, [_test("x", 4, "left", 0.9), _test("y", 4, "left", 0.9)])
    results.curves = pd.DataFrame(curves, columns=["cell_id", "window", "step", "metric", "value"])
    ranked = allocation.ranked_gate_curves(results, ["x", "y"], "left")  # [S, E, W]
    assert ranked.shape == (2, 4, 4)
    np.testing.assert_allclose(ranked[0], ranked[1])
    np.testing.assert_allclose(ranked[:, 0], 0.834, atol=1e-3)
    by_label = np.stack([allocation.gate_matrix(results, c, "left") for c in ("x", "y")]).mean(0)
    assert by_label.max() < 0.5  # the label average smears the two top experts
    shared = allocation.shared_top_by_window(results, ["x", "y"], ["left", "right"])
    np.testing.assert_array_equal(shared, [[1, 0, 0, 0], [1, 1, 1, 1]])
    stab = allocation.allocation_stability(results, ["x"], ["right"]).iloc[0]
    assert stab["stable"] == 1.0 and stab["windows"] == 2
    fig = figures.gate_curves(results)
    lines = fig.axes[4].get_lines()  # bottom row, actor, left: one line per rank
    assert [line.get_label() for line in lines[:4]] == [
        "top at the end",
        "runner-up",
        "third",
        "fourth",
    ]
    np.testing.assert_allclose(lines[0].get_ydata(), 0.834, atol=1e-3)


def test_model_in_force_from_the_resolved_configs():
    """The section 9 options with their defaults, and the parameters that differ from
    their defaults (here rank_base = 20 in one cell, with the manifest's defaults)."""
    from mjx_reach.analysis import report

    cells = [_cell("a", "two", "left+right", 0), _cell("b", "two", "left+right", 0, rank_base=20.0)]
    results = _results(cells, [_test("a", 3, "left", 0.9), _test("b", 3, "left", 0.9)])
    params = {
        "noise_reading": "calibrated",
        "noise_max": 10.0,
        "actor_distance_scale": 1.0,
        "init_expert_scale": 0.0,
        "actor_gate_critic_mix": 0.0,
        "rank_base": 6.0,
    }
    results.manifest = {
        **MANIFEST,
        "defaults": params,
        "resolved": {"a": {"params": params}, "b": {"params": {**params, "rank_base": 20.0}}},
    }
    options, differing = report.model_in_force(results)
    options = options.set_index("option (docs/model.md section 9)")
    assert options.loc["rank_base", "in force"] == "6, 20"
    assert options.loc["rank_base", "default"] == "6"
    assert options.loc["gating", "in force"] == "rank"
    assert options.loc["ability", "in force"].startswith("-")  # no sequential training
    assert list(differing["parameter"]) == ["rank_base"]
    assert differing.iloc[0]["values here"] == "20" and differing.iloc[0]["cells"] == "1 of 2"


def test_model_labels_and_pairs_from_columns():
    from mjx_reach.analysis.results import model_labels, pair_label

    cells = pd.DataFrame(
        [
            _cell("a", "two", "left+right", 0, rank_base=2.0),
            _cell("b", "two", "left+right", 0, gating="softmax", rank_base=2.0),
            _cell("c", "two", "left+right", 0, rank_base=20.0),
        ]
    )
    assert list(model_labels(cells)) == [
        "4E rank rank_base=2",
        "4E softmax rank_base=2",
        "4E rank rank_base=20",
    ]
    assert list(pair_label(cells)) == ["4E rank_base=2", "4E rank_base=2", "4E rank_base=20"]


def test_an_unknown_bootstrap_method_is_refused_by_name():
    for call in (
        lambda: stats.bootstrap_ci([0.1, 0.5, 0.9], method="bca"),
        lambda: stats.bootstrap_ci([0.5] * 4, method="bca"),
        lambda: stats.aggregate([0.1, 0.5, 0.9], method="bca"),
    ):
        with pytest.raises(ValueError, match=r"'bca'.*'percentile', 'BCa'"):
            call()


def test_forward_transfer_s_interval_resamples_the_baseline_too():
    """Issue 30: FT = (AUC - AUC_b) / (1 - AUC_b) with AUC_b near 1 moves a lot with the
    baseline's seeds; the continual table's interval resamples them as well as the rows',
    so it is wider than the interval that holds AUC_b at its mean, around the same IQM."""
    baseline = (0.90, 0.97, 0.93, 0.95)
    rows = pd.DataFrame(
        {
            "auc": [0.50, 0.62, 0.55, 0.71, 0.58, 0.66, 0.60, 0.52],
            "phase_seconds": 100.0,
            "baseline_aucs": [baseline] * 8,
        }
    )
    both = continual.transfer_of(rows)
    b = float(np.mean(baseline))
    fixed = stats.aggregate((rows["auc"] - b) / (1 - b))
    assert both.iqm == pytest.approx(fixed.iqm)
    assert both.ci_low < fixed.ci_low - 0.5 and both.ci_high > fixed.ci_high + 0.5
    one_seed = continual.transfer_of(rows.assign(baseline_aucs=[(b,)] * 8))
    assert one_seed.iqm == pytest.approx(fixed.iqm)
    assert one_seed.ci_high - one_seed.ci_low < both.ci_high - both.ci_low
