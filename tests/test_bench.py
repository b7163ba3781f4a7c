"""`mjx-reach bench --quick`: the JSON's schema, and every figure positive and finite
(never a speed threshold: speed targets live in the benchmark, not in tests)."""

import json

import pytest

from mjx_reach.cli import main as cli_main
from mjx_reach.tools import bench


@pytest.mark.slow  # about 2.5 min cold: a dozen programs compiled; `pytest -m slow`
def test_quick_bench_writes_a_complete_result(tmp_path, capsys):
    assert cli_main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "NumPy/MuJoCo twin" in printed and "floor" in printed
    result = json.loads((tmp_path / "bench.json").read_text())
    assert (tmp_path / "bench.txt").read_text().strip() in printed  # the table, as printed
    for key in (
        "machine",
        "training",
        "floor",
        "twin_steps_per_s",
        "world",
        "compile",
        "memory",
        "summary",
        "breakdown",
        "peer",
    ):
        assert key in result
    peer = result["peer"][0]
    assert set(peer) == {"batch", "one_process", "all_cores", "processes", "steps"}
    assert "peer all" in printed and "the peer's best" in printed
    assert result["summary"]["speedup_over_peer"] > 0
    assert result["quick"] is True and len(result["machine"]["devices"]) >= 1
    row = result["training"][0]
    assert set(row) == {
        "batch",
        "one_device",
        "all_devices",
        "n_devices",
        "cores_busy_one_device",
        "cores_busy_all_devices",
    }
    assert set(result["compile"]) == {"cold", "warm"}
    assert result["world"]["mjx"][0]["batch"] == 2 and "world alone" in printed
    # the world with MJX's LAPACK calls, the "before" of mjx_reach.world.linalg, beside it
    assert result["world"]["mjx"][0]["lapack_control_steps_per_s"] > 0 and "LAPACK" in printed
    (before_after,) = result["linalg_before_after"]  # the closed-form Cholesky's effect
    assert before_after["batch"] == 2 and before_after["speedup"] > 0
    assert len(before_after["rounds"]["before_lapack"]) == 1 and "closed form" in printed
    chunks = result["chunks"]  # the runner's chunks of a device's replicates, alternating
    assert chunks["batch"] == 8 and set(chunks["best"]) == {"None", "2"}
    assert len(chunks["rounds"]["2"]) == 1 and "each device's replicates" in printed
    assert {"compile_s", "total_s"} <= set(result["compile"]["cold"])
    assert {"batch", "mb_per_replicate", "baseline_mb"} <= set(result["memory"][0])
    parts = result["breakdown"]
    assert parts["batch"] == 2 and "breakdown at batch 2" in printed
    for part in ("world", "perception", "agent", "draws", "control_step", "floor"):
        assert set(parts[part]) == {
            "replicate_steps_per_s",
            "us_per_replicate_step",
            "bytes_per_replicate_step",
        }
    # The floor kernel moves every weight and trace twice (read, write): its byte count is
    # the model's size, 4 experts x (2 x 2205 actor + 2205 critic) x 2 (weights, traces)
    # + 2 gates x 4 x 441, in float32, read and written.
    assert parts["floor"]["bytes_per_replicate_step"] == 2 * 4 * (4 * 3 * 2205 * 2 + 2 * 4 * 441)
    parts_us = sum(
        parts[p]["us_per_replicate_step"] for p in ("world", "perception", "agent", "draws")
    )
    assert parts["step_over_parts"] == pytest.approx(
        parts["control_step"]["us_per_replicate_step"] / parts_us
    )
    assert "the whole step over the sum of its parts" in printed
    bench.check_result(result)  # raises on any non-positive or non-finite figure


def test_check_result_rejects_bad_figures():
    with pytest.raises(ValueError, match="training"):
        bench.check_result({"training": [{"batch": 1, "one_device": float("nan")}]})
    with pytest.raises(ValueError):
        bench.check_result({"twin_steps_per_s": 0.0})


def test_the_committed_bench_result_is_checked_and_formatted():
    """The last full bench run (docs/bench/bench.json) passes the checks and formats into
    the table committed beside it."""
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs" / "bench"
    result = json.loads((docs / "bench.json").read_text())
    bench.check_result(result)
    table = bench.format_table(result)
    assert table.strip() == (docs / "bench.txt").read_text().strip()


@pytest.mark.slow  # the sweep twice, each in a fresh process with an empty cache
def test_the_sweep_is_timed_before_and_after_the_runner_s_chunks(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(
        'name = "tiny"\ntrain_seconds = 2.0\nwindow_steps = 20\nseeds = 2\n'
        'experiments = ["two"]\nn_experts = [2]\ngating = ["rank"]\nsave_agents = false\n'
    )
    out = tmp_path / "out"
    assert cli_main(["bench", "--sweep", str(spec), "--sweep-only", "--out", str(out)]) == 0
    result = json.loads((out / "sweep.json").read_text())
    sweep = result["sweep"]
    assert sweep["cells"] == 2 and sweep["before_wall_s"] > 0 and sweep["after_wall_s"] > 0
    assert sweep["speedup"] == pytest.approx(sweep["before_wall_s"] / sweep["after_wall_s"])
    assert "in the runner's chunks of 16" in capsys.readouterr().out
    assert cli_main(["bench", "--sweep-only"]) == 2  # needs --sweep: one line, no traceback
