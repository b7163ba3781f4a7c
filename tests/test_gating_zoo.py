"""Issue 28 end to end: every gating kind and the example plugin's gates trained in one
compiled batch, the report's gating section from it, its statistics against hand-worked
numbers, and the one-line refusals of bad gates and bad plugins."""

import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest
from notebook_runs import run_notebook, shown_text, shows_figure, table_rows

from mjx_reach.agent import gating
from mjx_reach.agent.plugins import PluginError, check_gate, load_plugin
from mjx_reach.analysis import gating_zoo as zoo
from mjx_reach.analysis.report import build_report
from mjx_reach.analysis.results import load_results
from mjx_reach.sweep import SpecError, SweepRun, load_spec
from mjx_reach.sweep.plan import plan_batches

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "sweeps" / "plugins" / "sharp_gates.py"

ZOO = f"""
name = "zoo"
description = "every gating kind and two plugin gates, tiny"
plugins = ["{PLUGIN}"]
train_seconds = 10.0
window_steps = 100
seeds = 2
experiments = ["two"]
knockouts = true
eval_every = 1
max_batch = 32
[models.rank_b6]
n_experts = 4
[models.softmax]
n_experts = 4
gating = "softmax"
[models.top_2]
n_experts = 4
gating = "top_k"
[models.winner_take_all]
n_experts = 4
gating = "winner_take_all"
[models.noisy_top_2]
n_experts = 4
gating = "noisy_top_k"
[models.annealed_softmax]
n_experts = 4
gating = "annealed_softmax"
[models.gumbel_softmax]
n_experts = 4
gating = "gumbel_softmax"
[models.sharp_softmax]
n_experts = 4
gating = "sharp_softmax"
[sequences.left-then-right]
phases = [{{ conditions = ["left"], seconds = 5.0 }}, {{ conditions = ["right"], seconds = 5.0 }}]
[sequences.right-alone]
phases = [{{ conditions = ["right"], seconds = 5.0 }}]
[trajectories]
seeds = []
"""


@pytest.fixture(scope="module")
def zoo_results(tmp_path_factory):
    directory = tmp_path_factory.mktemp("zoo")
    spec_path = directory / "zoo.toml"
    spec_path.write_text(ZOO)
    spec = load_spec(spec_path)
    out = directory / "results"
    SweepRun(spec, ZOO, out).run(progress=False)
    return out


def test_every_kind_shares_one_compiled_batch(tmp_path):
    path = tmp_path / "zoo.toml"
    path.write_text(ZOO)
    spec = load_spec(path)
    batches = plan_batches(spec)
    ten_seconds = [b for b in batches if b.cells[0].train_seconds == 10.0]
    assert len(ten_seconds) == 1  # the experiments and the 10 s sequence together
    kinds = ten_seconds[0].train_config(4.0).agent.gating_kinds
    assert set(kinds) == {c.gating for c in spec.cells()} | {"rank", "softmax"}


@pytest.mark.slow  # its own program (every kind); the default run checks the study below
def test_the_zoo_trains_every_kind_and_reports_it(zoo_results):
    results = load_results(zoo_results)
    assert results.missing.empty
    assert set(results.done["gating"]) == {
        "rank",
        "softmax",
        "top_k",
        "winner_take_all",
        "noisy_top_k",
        "annealed_softmax",
        "gumbel_softmax",
        "sharp_softmax",
    }
    seeds = zoo.seed_rows(results)
    assert len(seeds) == 8 * 2 and seeds["experiment"].eq("two").all()
    # the per-seed rows are the raw tables' last tests
    ev = results.final_eval()
    for _, row in seeds.iterrows():
        mine = ev[ev["cell_id"] == row["cell_id"]].set_index("condition")
        assert row["success_left"] == mine.loc["left", "success"]
        assert row["actors_apart"] == (
            mine.loc["left", "actor_expert"] != mine.loc["right", "actor_expert"]
        )
    # sparse gates are exactly zero outside the selection at the last test
    wta = ev[ev["gating"] == "winner_take_all"]
    gates = np.stack(wta["actor_gates"].map(np.asarray).to_list())
    assert ((gates == 0.0) | (gates == 1.0)).all()
    top2 = np.stack(ev[ev["gating"] == "top_k"]["actor_gates"].map(np.asarray).to_list())
    assert ((top2 > 0).sum(axis=1) == 2).all()
    # under eq. 10 a hard gate never learns: its allocation is step 0's
    assert seeds[seeds["model"] == "winner_take_all"]["allocation_unchanged"].all()
    sequential = zoo.sequential_rows(results)
    assert len(sequential) == 8 * 2 and sequential["first"].eq("left").all()
    report = build_report(zoo_results, agents=False).read_text()
    assert "## Which gate keeps skills apart" in report
    for model in ("rank_b6", "winner_take_all", "sharp_softmax"):
        assert f"| two | {model} |" in report
    out = zoo_results / "report"
    assert (out / "gating_zoo_headline.csv").exists() and (out / "gating_zoo_profiles.png").exists()
    headline = pd.read_csv(out / "gating_zoo_headline.csv")
    assert list(headline["model"]) == list(dict.fromkeys(seeds["model"]))


def test_stochastic_gates_draw_from_the_replicate_key():
    from mjx_reach.training.train import Params, TrainConfig, Trainer, experiment_mask

    config = TrainConfig(train_seconds=1.0, window_steps=5)
    config = config.__class__(
        agent=config.agent.__class__(gating_kinds=("rank", "softmax", "gumbel_softmax")),
        train_seconds=1.0,
        window_steps=5,
    )
    trainer = Trainer(config)
    mask = experiment_mask(["left", "right"])
    draw_steps = jax.jit(trainer.draw_steps, static_argnums=3)  # op by op: some 70 programs
    a = draw_steps(jax.random.key(1), Params(), mask, 5)
    b = draw_steps(jax.random.key(1), Params(), mask, 5)
    c = draw_steps(jax.random.key(2), Params(), mask, 5)
    np.testing.assert_array_equal(a.gate_noise, b.gate_noise)
    assert not np.array_equal(np.asarray(a.gate_noise), np.asarray(c.gate_noise))
    assert a.gate_noise.shape == (5, 2, 4)
    # the other draws are the ones the default program makes
    default = Trainer(TrainConfig(train_seconds=1.0, window_steps=5))
    d = jax.jit(default.draw_steps, static_argnums=3)(jax.random.key(1), Params(), mask, 5)
    assert d.gate_noise is None
    np.testing.assert_array_equal(a.noise, d.noise)


# ------------------------------------------------------------------ statistics by hand
def _seeds(model: str, apart: list[bool], worst: list[float], start=None) -> pd.DataFrame:
    n = len(apart)
    return pd.DataFrame(
        {
            "experiment": "two",
            "model": model,
            "seed": range(n),
            "actors_apart": apart,
            "apart_at_step_0": start if start is not None else [True] * n,
            "allocation_unchanged": [False] * n,
            "all_learned": [w >= 0.85 for w in worst],
            "worst": worst,
            "kept_mean": [0.5] * n,
        }
    )


def test_improvement_by_hand():
    assert zoo.improvement([1.0, 2.0], [0.0, 0.0])[0] == 1.0
    assert zoo.improvement([1.0, 2.0], [0.0, 0.0])[1:] == (1.0, 1.0)
    # P(X > Y): pairs (1 vs 0, 1 vs 3, 2 vs 0, 2 vs 3) = 2 of 4 wins
    assert zoo.improvement([1.0, 2.0], [0.0, 3.0])[0] == 0.5
    # ties count one half
    assert zoo.improvement([1.0], [1.0])[0] == 0.5


def test_headline_and_verdict_by_hand():
    seeds = pd.concat(
        [
            _seeds("rank_b6", [True] * 8 + [False] * 8, [0.9] * 16),
            _seeds("winner_take_all", [True] * 14 + [False] * 2, [0.5] * 16, [True] * 16),
        ]
    )
    table = zoo.headline_table(seeds).set_index("model")
    # Wilson 95 % of 8/16 = [28, 72] %, of 14/16 = [64, 97] %
    assert table.loc["rank_b6", "actor experts apart"] == "8/16 seeds (50% [28, 72])"
    assert table.loc["winner_take_all", "actor experts apart"] == "14/16 seeds (88% [64, 97])"
    against = zoo.against_reference(seeds).set_index("model")
    assert against.loc["winner_take_all", "apart: model vs reference"] == "14/16 vs 8/16"
    assert against.loc["winner_take_all", "P(worst handle > rank_b6)"].startswith("0.00")
    lines = zoo.verdict(seeds)
    assert len(lines) == 1 and lines[0].startswith("winner_take_all separates")
    assert "14/16 seeds" in lines[0]
    # nothing above one half: the verdict says so, naming the most
    lines = zoo.verdict(seeds[seeds["model"] == "rank_b6"])
    assert lines[0].startswith("No gate separates") and "rank_b6, 8/16" in lines[0]


# ------------------------------------------------------------------ bad input
BAD = [
    ("gating = ['max']", "field 'gating.0': Value error, unknown gating kind 'max'"),
    (
        "gating = ['top_k']\nn_experts = [2]\n[overrides]\ntop_k = 3.0",
        "field 'overrides.top_k': top_k = 3 for top_k gating with 2 experts: more than 2",
    ),
    (
        "[models.a]\nn_experts = 4\ngating = 'noisy_top_k'\ntop_k = 5.0",
        "field 'models.a.top_k': top_k = 5 for noisy_top_k gating with 4 experts",
    ),
    (
        "gating = ['softmax']\n[overrides]\nsoftmax_temperature = 0.0",
        "field 'overrides': Value error, softmax_temperature = 0.0 is outside (0.0, inf]",
    ),
    (
        "[models.a]\nn_experts = 4\ngating = 'annealed_softmax'\nanneal_temperature_end = -0.1",
        "field 'models.a': Value error, anneal_temperature_end = -0.1 is outside",
    ),
    ("plugins = ['nowhere.py']", "field 'plugins.0': "),
]


@pytest.mark.parametrize(("body", "message"), BAD)
def test_bad_gates_are_one_line_naming_the_field(tmp_path, body, message):
    path = tmp_path / "bad.toml"
    path.write_text(f"name = 'bad'\n{body}\n")
    with pytest.raises(SpecError) as err:
        load_spec(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text


PLUGINS = {
    "negative": ("return jnp.array([1.5] + [-0.5] * (p.shape[0] - 1))[: p.shape[0]]", "negative"),
    "not_one": ("return jnp.full(p.shape, 0.5)", "sum to"),
    "shape": ("return jnp.ones(p.shape[0] + 1) / (p.shape[0] + 1)", "wrong shape"),
    "nan": ("return p * jnp.nan", "NaN"),
}


@pytest.mark.parametrize("case", sorted(PLUGINS))
def test_a_gate_that_is_not_a_distribution_is_refused(tmp_path, case):
    body, words = PLUGINS[case]
    plugin = tmp_path / f"{case}.py"
    plugin.write_text(
        "import jax.numpy as jnp\nfrom mjx_reach.agent.gating import register_gate\n\n"
        f"@register_gate('bad_{case}')\ndef gate(p, r):\n    {body}\n"
    )
    with pytest.raises(PluginError) as err:
        load_plugin(plugin)
    text = str(err.value)
    assert text.startswith(str(plugin)) and f"'bad_{case}'" in text and words in text
    assert "\n" not in text
    assert f"bad_{case}" not in gating.GATING_KINDS  # refused: nothing left registered


def test_a_plugin_without_a_gate_or_missing_is_refused(tmp_path):
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(PluginError, match="registers no gate"):
        load_plugin(empty)
    with pytest.raises(PluginError, match="no such plugin file"):
        load_plugin(tmp_path / "missing.py")
    broken = tmp_path / "broken.py"
    broken.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(PluginError, match="fails to run .RuntimeError: boom"):
        load_plugin(broken)


def test_the_example_plugin_passes_its_checks_and_is_traced():
    names = load_plugin(PLUGIN)
    assert names == ("sharp_softmax", "top_two_equal")
    for name in names:
        check_gate(name, gating.plugin_gates()[name], str(PLUGIN))
    code = gating.GATING_KINDS["top_two_equal"]
    assert code >= len(gating.SPARSE_KINDS) + 4  # after every built-in kind
    g = np.exp(
        np.asarray(
            gating.log_gates(
                jax.numpy.array([1.0, 3.0, 2.0, 0.0]), code, gating.GateSettings(), None
            )
        )
    )
    assert g.tolist() == [0.0, 0.5, 0.5, 0.0]


def test_a_bad_plugin_writes_nothing_from_the_command_line(tmp_path):
    plugin = tmp_path / "neg.py"
    plugin.write_text(
        "import jax.numpy as jnp\nfrom mjx_reach.agent.gating import register_gate\n\n"
        "@register_gate('neg')\ndef gate(p, r):\n    return -jnp.ones(p.shape)\n"
    )
    spec = tmp_path / "s.toml"
    spec.write_text(f"name = 's'\nplugins = ['{plugin.name}']\ngating = ['neg']\n")
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "mjx_reach.cli", "sweep", str(spec), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "field 'plugins.0'" in lines[0] and "negative gate" in lines[0]
    assert not out.exists()


@pytest.mark.slow  # on the zoo; the default run runs it on the shared study below
def test_notebook_10_runs_on_the_zoo(zoo_results, monkeypatch):
    """The notebook shows the package's tables (their rows), both figures and the verdict."""
    cells = run_notebook(REPO / "notebooks" / "10_gating_zoo.ipynb", zoo_results, monkeypatch)
    results = load_results(zoo_results)
    finished = f"{len(results.done)} of {len(results.cells)} cells finished in {zoo_results}"
    assert shown_text(cells[None][0]).strip() == finished
    seeds = zoo.seed_rows(results)
    for source, frame in (
        ("zoo.headline_table(seeds)", zoo.headline_table(seeds)),
        ("zoo.against_reference(seeds)", zoo.against_reference(seeds)),
        (
            "zoo.sequential_table(zoo.sequential_rows(results))",
            zoo.sequential_table(zoo.sequential_rows(results)),
        ),
    ):
        assert table_rows(cells[source]) == len(frame) > 0, source
    for source in ("zoo.separation_figure(seeds)", "zoo.profile_figure(seeds)"):
        assert shows_figure(cells[source]), source
    assert shown_text(cells[None][-1]).strip() == "\n".join(zoo.verdict(seeds, "two"))


# ------------------------------------------------------------------ on the shared study
# study_results: tests/conftest.py (the report's tiny study: rank and softmax, knock-outs,
# sequences), run once for this file and tests/test_report.py.
def test_the_rows_on_a_rank_and_softmax_study(study_results):
    """The per-seed rows against the raw tables, the initial allocation against the
    package's separation table, and the sequential rows against continual's."""
    from mjx_reach.analysis import allocation, continual

    results = load_results(study_results)
    assert not zoo.is_zoo(results)  # two kinds: no gating section in the report
    seeds = zoo.seed_rows(results)
    ev = results.final_eval()
    four = ev[(ev["n_experts"] == 4) & (ev["experiment"] == "two") & (ev["phases"] == "")]
    assert len(seeds) == four["cell_id"].nunique() > 0
    for _, row in seeds.iterrows():
        mine = four[four["cell_id"] == row["cell_id"]].set_index("condition")
        assert row["worst"] == mine["success"].min()
        assert row["actors_apart"] == (mine["actor_expert"].nunique() == 2)
    separation = allocation.separation_table(results)
    assert len(separation) == seeds.groupby(["experiment", "model"]).ngroups
    for _, row in separation.iterrows():
        mine = seeds[(seeds["model"] == row["model"]) & (seeds["experiment"] == row["experiment"])]
        assert int(row["apart at step 0"]) == int(mine["apart_at_step_0"].sum())
    k = results.knockouts
    k = k[(k["network"] == "actor") & k["in_experiment"]]
    cell = seeds.iloc[0]
    mine = k[k["cell_id"] == cell["cell_id"]]
    kept = (mine["success"] / mine["intact_success"]).where(mine["intact_success"] > 0)
    assert np.isclose(cell["kept_mean"], kept.mean(), equal_nan=True)
    sequential = zoo.sequential_rows(results)
    transfer = continual.transfer_rows(results)
    transfer = transfer[(transfer["n_experts"] > 1) & (transfer["phase"] == 1)]
    assert len(sequential) == len(transfer) > 0
    np.testing.assert_array_equal(
        np.sort(sequential["forward_transfer"].to_numpy()),
        np.sort(transfer["forward_transfer"].to_numpy()),
    )
    table = zoo.headline_table(seeds)
    assert len(table) == seeds.groupby(["experiment", "model"]).ngroups
    assert not zoo.sequential_table(sequential).empty
    assert zoo.profile_figure(seeds) is not None and zoo.separation_figure(seeds) is not None


def test_notebook_10_runs_on_the_study(study_results, monkeypatch):
    cells = run_notebook(REPO / "notebooks" / "10_gating_zoo.ipynb", study_results, monkeypatch)
    results = load_results(study_results)
    seeds = zoo.seed_rows(results)
    assert table_rows(cells["zoo.headline_table(seeds)"]) == len(zoo.headline_table(seeds))
    assert shows_figure(cells["zoo.profile_figure(seeds)"])
