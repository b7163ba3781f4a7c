"""The ``mjx-reach`` command line: argparse only, one function per command."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the command line imports what it needs when a command runs
    from mjx_reach.core.interrupt import Interrupted
    from mjx_reach.sweep.executors import SweepRun

USER_ERROR = 2


def _fail(message: str) -> int:
    print(f"mjx-reach: error: {message}", file=sys.stderr)
    return USER_ERROR


def _run_interruptibly(run: SweepRun, **options) -> dict:
    """``run.run(**options)`` (a SweepRun) stopping at its next safe point on SIGINT or
    SIGTERM, with :class:`~mjx_reach.core.interrupt.Interrupted` (see :func:`_interrupted`)."""
    from mjx_reach.core.interrupt import stop_on_signals

    with stop_on_signals():
        return run.run(**options)


def _interrupted(run: SweepRun, stop: Interrupted, resume_argv: list[str]) -> int:
    """The one line (on stderr) of a sweep a signal stopped: how far it got and the
    command that continues it; the exit status is the shell's for that signal (130, 143)."""
    command = shlex.join(["mjx-reach", *resume_argv])
    print(
        f"{run.spec.name}: interrupted by {stop.signal_name} after "
        f"{run.cells_done()}/{len(run.cells)} cells; resume with: {command}",
        file=sys.stderr,
    )
    return stop.exit_code


def _with_resume(argv: list[str], *extra: str) -> list[str]:
    """The command line ``argv`` with ``--resume`` (unless there) and ``extra``."""
    return [*argv, *extra, *([] if "--resume" in argv else ["--resume"])]


# ------------------------------------------------------------------ sweeps
def _sweep(args: argparse.Namespace) -> int:
    from mjx_reach.core.interrupt import Interrupted
    from mjx_reach.sweep import ResultsError, SpecError, SweepRun, load_spec, read_spec_text

    try:
        spec = load_spec(args.spec, plugins=args.plugin or ())
        run = SweepRun(
            spec,
            read_spec_text(args.spec),
            Path(args.out),
            resume=args.resume,
            allow_mixed_code=args.allow_mixed_code,
        )
        t0 = time.perf_counter()
        counts = _run_interruptibly(
            run, executor=args.executor, scheduler=args.scheduler, progress=not args.quiet
        )
    except (SpecError, ResultsError) as err:
        return _fail(str(err))
    except Interrupted as stop:
        return _interrupted(run, stop, _with_resume(args.argv))
    print(
        f"sweep {spec.name!r}: {counts['cells']} cells in {len(run.batches)} batches, "
        f"{time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    print(summary_table(Path(args.out)))
    return 0


def summary_table(directory: Path) -> str:
    """Final noise-free test success per experiment, model and condition (over seeds)."""
    from mjx_reach.analysis.results import load_results

    final = load_results(directory).final_eval()
    if final.empty:
        return "(no finished cells yet)"
    table = (
        final.groupby(["experiment", "model", "condition"], sort=False)["success"]
        .agg(["mean", "min", "max", "count"])
        .rename(columns={"mean": "success_mean", "count": "seeds"})
    )
    return table.to_string(float_format=lambda v: f"{100 * v:.1f}%")


def _status(args: argparse.Namespace) -> int:
    from mjx_reach.sweep import ResultsError, status

    try:
        info = status(Path(args.dir))
    except ResultsError as err:
        return _fail(str(err))
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    eta = info["eta_seconds"]
    state = "running" if info["running"] else info["status"]
    print(
        f"{info['name']}: {state}, cells {info['cells_done']}/{info['cells_total']} done"
        + (f", {info['diverged']} diverged" if info["diverged"] else "")
        + (f", ETA {eta / 60:.1f} min" if eta else "")
    )
    return 0


def _one_cell_raw(args: argparse.Namespace, name: str) -> dict:
    """The raw spec of one replicate from the shared options of ``train`` and
    ``diagnose``; a malformed ``--set`` raises ValueError with its one-line message."""
    overrides = {}
    for item in args.set or []:
        key, _, value = item.partition("=")
        if not key or not value:
            raise ValueError(f"--set {item}: expected NAME=VALUE")
        try:
            overrides[key] = float(value)
        except ValueError:
            overrides[key] = value  # an option's name (noise_reading=literal)
    from mjx_reach.world.env import CONDITIONS

    experiment = args.experiment
    if "," in experiment or experiment in CONDITIONS:  # a list of conditions
        experiment = [c for c in experiment.split(",") if c]
    return {
        "name": name,
        "train_seconds": args.seconds,
        "window_steps": args.window_steps,
        "seeds": [args.seed],
        "experiments": [experiment],
        "n_experts": [args.experts],
        "gating": [args.gating],
        "plugins": [str(Path(p).resolve()) for p in getattr(args, "plugin", None) or []],
        "overrides": overrides,
        "trajectories": {"seeds": [args.seed]},
    }


def _train(args: argparse.Namespace) -> int:
    """One replicate, as a one-cell sweep (into --out, or a temporary directory)."""
    import tempfile

    from mjx_reach.core.interrupt import Interrupted
    from mjx_reach.sweep import ResultsError, SpecError, SweepRun, parse_spec

    if args.resume and not args.out:
        return _fail("--resume: give the --out of the run to continue")
    try:
        raw = _one_cell_raw(args, "train")
    except ValueError as err:
        return _fail(str(err))
    try:
        spec = parse_spec(raw, source="mjx-reach train")
        out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="mjx-reach-train-"))
        run = SweepRun(spec, json.dumps(raw), out, resume=args.resume)
        _run_interruptibly(run, progress=not args.quiet)
    except (SpecError, ResultsError) as err:
        return _fail(str(err))
    except Interrupted as stop:  # the temporary --out, if none was given, is named
        extra = [] if args.out else ["--out", str(out)]
        return _interrupted(run, stop, _with_resume(args.argv, *extra))
    print(summary_table(out))
    print(f"results in {out}")
    return 0


def _diagnose(args: argparse.Namespace) -> int:
    """Trace the first steps of one replicate and print the allocation diagnosis."""
    from mjx_reach.sweep import SpecError, parse_spec
    from mjx_reach.tools.diagnose import summarise, trace_cell

    try:
        spec = parse_spec(_one_cell_raw(args, "diagnose"), source="mjx-reach diagnose")
    except (ValueError, SpecError) as err:
        return _fail(str(err))
    (cell,) = spec.cells()
    table = summarise(trace_cell(cell, args.steps), block=args.block)
    if args.csv:
        from mjx_reach.core.atomic import atomic_write_bytes

        atomic_write_bytes(Path(args.csv), table.to_csv(index=False).encode())
    with pd_options():
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    return 0


def pd_options():
    import pandas as pd

    return pd.option_context("display.width", 250, "display.max_columns", 60)


# ------------------------------------------------------------------ demos
def _rollout(args: argparse.Namespace) -> int:
    """A short batched rollout of the world with random equilibrium points."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_reach.world.env import CONDITIONS, World, WorldConfig, WorldParams

    world = World(WorldConfig(contact_mode=args.contact_mode))
    params = WorldParams()
    batch, steps = args.batch, args.steps
    low = jnp.asarray(world.joint_low, jnp.float32)
    high = jnp.asarray(world.joint_high, jnp.float32)

    def run(key):
        k_reset, k_cond, k_ep = jax.random.split(key, 3)
        condition = jax.random.randint(k_cond, (), 0, 3)
        state = world.reset(params, k_reset, condition)

        def body(carry, key):
            state, ep = carry
            k_new, k_switch, k_reset = jax.random.split(key, 3)
            # hold each random equilibrium point for about half a second
            switch = jax.random.uniform(k_switch) < 0.1
            ep = jnp.where(switch, jax.random.uniform(k_new, (2,), jnp.float32, low, high), ep)
            state, reward, terminated, truncated = world.step(params, state, ep)
            ended = terminated | truncated
            fresh = world.reset(params, k_reset, state.condition)
            state = jax.tree.map(lambda a, b: jnp.where(ended, a, b), fresh, state)
            return (state, ep), (reward, terminated, truncated)

        first_ep = jax.random.uniform(k_ep, (2,), jnp.float32, low, high)
        keys = jax.random.split(key, steps)
        return jax.lax.scan(body, (state, first_ep), keys)[1]

    fn = jax.jit(jax.vmap(run))
    keys = jax.random.split(jax.random.key(args.seed), batch)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    reward, terminated, truncated = jax.block_until_ready(fn(keys))
    run_s = time.perf_counter() - t0
    reward, terminated, truncated = map(np.asarray, (reward, terminated, truncated))
    print(
        f"world rollout: {batch} replicates x {steps} control steps "
        f"({world.config.control_period * 1000:.0f} ms, {world.config.substeps} substeps), "
        f"contact_mode={args.contact_mode}, conditions {', '.join(CONDITIONS)}"
    )
    print(
        f"  handle touches {int((terminated & (reward > 0)).sum())}, "
        f"cup touches {int((terminated & (reward < 0)).sum())}, "
        f"time-outs {int(truncated.sum())}"
    )
    print(
        f"  compile {compile_s:.1f} s, run {run_s:.2f} s: "
        f"{batch * steps / run_s:,.0f} control steps/s on {jax.devices()[0].platform}"
    )
    return 0


def _demo(args: argparse.Namespace) -> int:
    """The smoke sweep into ``results/smoke`` (resumed if already there, so a second demo
    only rewrites the report), its success table, and one line saying where the report is."""
    from mjx_reach.analysis.report import build_report
    from mjx_reach.core.interrupt import Interrupted
    from mjx_reach.core.provenance import code_version, same_code
    from mjx_reach.sweep import ResultsError, SpecError, SweepRun, load_spec, read_spec_text
    from mjx_reach.sweep.store import read_manifest

    out = Path(args.out)
    try:
        spec = load_spec(args.spec)
        resume = (out / "manifest.json").exists()
        if resume:  # results of other code are kept; this code's demo goes beside them
            old = read_manifest(out).get("environment", {}).get("code")
            code = code_version()
            if not same_code(old, code):
                out = out.with_name(f"{out.name}-{code['source_digest'][:10]}")
                resume = (out / "manifest.json").exists()
                print(f"{args.out} holds another version's demo; this one goes to {out}")
        run = SweepRun(spec, read_spec_text(args.spec), out, resume=resume)
        _run_interruptibly(run, progress=True)
        table = summary_table(out)
        report = build_report(out)
    except (SpecError, ResultsError) as err:
        return _fail(str(err))
    except Interrupted as stop:  # the same demo command resumes what it finds in --out
        return _interrupted(run, stop, list(args.argv))
    print(f"\n{spec.description}\n\nnoise-free test success (mean over seeds):\n{table}\n")
    print(f"report with learning curves and the success table: {report}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from mjx_reach.analysis.compare import build_comparison
    from mjx_reach.sweep import ResultsError

    try:
        path = build_comparison(args.a, args.b, args.out, args.label_a, args.label_b)
    except ResultsError as err:
        return _fail(str(err))
    print(f"comparison -> {path}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from mjx_reach.analysis.report import build_report
    from mjx_reach.sweep import ResultsError

    try:
        report = build_report(
            Path(args.dir), Path(args.out) if args.out else None, agents=not args.no_agents
        )
    except ResultsError as err:
        return _fail(str(err))
    print(f"report -> {report}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from mjx_reach.analysis import curve_numbers
    from mjx_reach.sweep import ResultsError
    from mjx_reach.sweep.store import export_results

    try:
        rows = export_results(Path(args.dir), Path(args.out), tuple(args.curves))
        numbers = curve_numbers.write(Path(args.dir), Path(args.out))
    except ResultsError as err:
        return _fail(str(err))
    rows.update({f"curve_numbers/{name}": n for name, n in numbers.items()})
    shown = ", ".join(f"{name} {n}" for name, n in rows.items())
    print(f"export -> {args.out} (rows: {shown})")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from mjx_reach.sweep import SpecError, load_spec
    from mjx_reach.tools import bench

    if args.sweep:
        try:
            load_spec(args.sweep)
        except SpecError as err:
            return _fail(str(err))
    if args.profile:
        return _profile(args)
    if args.before and not args.suite:
        return _fail("bench --before: only with --suite")
    if args.suite:
        return _suite(args)
    if args.sweep_only:
        if not args.sweep:
            return _fail("bench --sweep-only needs --sweep SPEC")
        result = bench.run_sweep_bench(args.sweep)
        bench.check_result(result)
        _print_and_write(result, bench.format_sweep(result), args.out, "sweep")
        return 0
    result = bench.run_bench(quick=args.quick, sweep=args.sweep, n_experts=args.experts)
    bench.check_result(result)
    _print_and_write(result, bench.format_table(result), args.out, "bench")
    return 0


def _print_and_write(result: dict, table: str, out: str | None, stem: str) -> None:
    """Print ``table``; with ``out``, write ``stem``.json (``result``) and ``stem``.txt."""
    print(table)
    if out:
        from mjx_reach.core.atomic import atomic_write_bytes, atomic_write_json

        directory = Path(out)
        atomic_write_json(directory / f"{stem}.json", result)
        atomic_write_bytes(directory / f"{stem}.txt", (table + "\n").encode())
        print(f"-> {directory / f'{stem}.json'}, {directory / f'{stem}.txt'}")


def _suite(args: argparse.Namespace) -> int:
    import time

    from mjx_reach.tools import bench, suite

    try:
        # the commit before first, then HEAD, one after the other on the same machine
        before = suite.time_fresh_clone(".", ref=args.before) if args.before else None
        timed = suite.time_fresh_clone(".")
    except suite.SuiteError as err:
        return _fail(f"bench --suite: {err}")
    result = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": bench.machine(),
        "suite": timed,
    }
    if before is not None:
        result["before"] = before
    _print_and_write(result, suite.format_suite(result), args.out, "suite")
    return 0


def _profile(args: argparse.Namespace) -> int:
    from mjx_reach.tools import profile

    if args.batch < 1:
        return _fail(f"--batch: must be at least 1, got {args.batch}")
    window = 20 if args.quick else 200
    result = profile.profile_training(args.batch, window, args.experts)
    _print_and_write(result, profile.format_profile(result), args.out, "profile")
    return 0


DESCRIPTION = """\
Train the hierarchical mixture-of-experts actor-critic of Caligiore et al. (2010) to
reach a cup handle with a simulated 2-DOF arm, many replicates at once, and report
what it learned. Start with `mjx-reach demo`; a sweep file (sweeps/*.toml) describes a
study; `mjx-reach COMMAND --help` explains each command."""


def _split(values: list[str] | None) -> list[str] | None:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]`` (arguments given either way)."""
    if not values:
        return None
    return [v for value in values for v in value.split(",") if v]


def _test(args: argparse.Namespace) -> int:
    from mjx_reach.core.atomic import atomic_write_parquet
    from mjx_reach.sweep import ResultsError
    from mjx_reach.trained.agents import AgentError
    from mjx_reach.trained.retest import retest

    out = Path(args.out)
    if out.suffix != ".parquet":
        return _fail(f"--out: {out}: the table is written as .parquet")
    if not out.parent.is_dir():
        return _fail(f"--out: {out}: no directory {out.parent}")
    selection = {}
    if args.cells:
        selection["cell_id"] = _split(args.cells)
    try:
        table = retest(
            args.results,
            conditions=_split(args.conditions),
            knockouts=_split(args.knockout) if args.knockout else None,
            window=args.window,
            **selection,
        )
    except (AgentError, ResultsError) as err:
        return _fail(str(err))
    atomic_write_parquet(out, table)
    with pd_options():
        shown = table[["cell_id", "condition", "knockout", "success"]]
        print(shown.to_string(index=False, max_rows=40))
    print(f"{len(table)} rows -> {out}")
    return 0


def _watch(args: argparse.Namespace) -> int:
    from mjx_reach.sweep import ResultsError
    from mjx_reach.trained.agents import AgentError, load_agents
    from mjx_reach.trained.watch import watch

    t0 = time.perf_counter()
    try:
        (agent,) = load_agents(args.results, window=args.snapshot, cell_id=args.cell)
        out, clip = watch(agent, args.condition, args.out, starts=args.starts, fps=args.fps)
    except (AgentError, ResultsError) as err:
        return _fail(str(err))
    except (FileNotFoundError, ValueError) as err:
        return _fail(str(err).splitlines()[0])
    outcomes = ", ".join(clip.outcome)
    print(
        f"{len(clip.time)} frames ({clip.time[-1] + 0.05:.2f} s simulated; trials: {outcomes}) "
        f"in {time.perf_counter() - t0:.1f} s -> {out}"
    )
    return 0


def _command(sub, name: str, func, summary: str, example: str, details: str = ""):
    """A subcommand with its one-line summary, a paragraph and an example."""
    description = summary[0].upper() + summary[1:] + "." + (f"\n\n{details}" if details else "")
    parser = sub.add_parser(
        name,
        help=summary,
        description=description,
        epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.set_defaults(func=func)
    return parser


def _add_demo(sub) -> None:
    demo = _command(
        sub,
        "demo",
        _demo,
        "run the small default sweep and write its report",
        "mjx-reach demo",
        "Trains 1 and 4 experts on one and two handles for a few seeds (a few minutes on\n"
        "2 CPU cores), prints the success table and the path of the report.",
    )
    demo.add_argument("--spec", default="sweeps/smoke.toml", help="sweep file to run")
    demo.add_argument("--out", default="results/smoke", help="results directory")


def _add_sweep(sub) -> None:
    sweep = _command(
        sub,
        "sweep",
        _sweep,
        "run a sweep file into a results directory",
        "mjx-reach sweep sweeps/paper.toml --out results/paper",
        "Cells with the same static shape run as one batch sharded over every local\n"
        "device. Progress is checkpointed; after a kill, --resume continues.\n\n"
        "Ctrl-C (SIGINT) or SIGTERM stops the sweep after the current window, with a\n"
        "checkpoint, prints the command that resumes it and exits with 130 or 143; a\n"
        "second one stops it at once, keeping the last checkpoint (as a kill does).",
    )
    sweep.add_argument("spec", help="the sweep file (TOML), e.g. sweeps/paper.toml")
    sweep.add_argument("--out", required=True, help="results directory to create (or resume)")
    sweep.add_argument(
        "--resume", action="store_true", help="continue an interrupted sweep in --out"
    )
    sweep.add_argument(
        "--allow-mixed-code",
        action="store_true",
        help="with --resume: continue even though --out was started by other code; every "
        "cell records the code it ran with and the report lists the mix",
    )
    sweep.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="run the batches in this process (local) or as Dask tasks (dask)",
    )
    sweep.add_argument(
        "--scheduler", default=None, help="Dask scheduler address, e.g. tcp://host:8786"
    )
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument(
        "--plugin",
        action="append",
        metavar="FILE",
        help="a Python file registering gates of its own (docs/model.md section 3a), added "
        "to the sweep file's plugins; repeatable",
    )


def _add_status(sub) -> None:
    st = _command(
        sub,
        "status",
        _status,
        "cells done / total and the ETA of a results directory",
        "mjx-reach status results/paper",
    )
    st.add_argument("dir", help="results directory")
    st.add_argument("--json", action="store_true", help="print the status as JSON")


def _add_report(sub) -> None:
    report = _command(
        sub,
        "report",
        _report,
        "figures, tables and report.md of a results directory",
        "mjx-reach report results/paper --out docs/results/paper",
        "Picks its sections from what the directory holds: Table 1 and the paper's\n"
        "claims, allocation, gating ablation, readings (sweeps with variants), knock-outs,\n"
        "sequential training (forgetting, transfer), numbers of experts.",
    )
    report.add_argument("dir", help="results directory")
    report.add_argument("--out", default=None, help="output directory (default DIR/report)")
    report.add_argument(
        "--no-agents",
        action="store_true",
        help="skip the sections that re-run saved agents (contact sheets, policy field)",
    )


def _add_export(sub) -> None:
    export = _command(
        sub,
        "export",
        _export,
        "copy a results directory's per-seed data (no agents, no checkpoints) for committing",
        "mjx-reach export results/paper --out docs/results/paper/data/paper",
        "Writes the manifest, cells and every test (eval, knock-outs, generalisation,\n"
        "trajectories) as Parquet, and under curve_numbers/ the numbers the reports read\n"
        "off the curves, per cell: a results directory that `mjx-reach report` reads and\n"
        "whose tables it reproduces. Curves only of the metrics named (prefixes).",
    )
    export.add_argument("dir", help="results directory (a finished sweep)")
    export.add_argument("--out", required=True, help="directory to write (created)")
    export.add_argument(
        "--curves",
        nargs="*",
        default=[],
        metavar="PREFIX",
        help="keep the curves whose metric starts with one of these (default: none)",
    )


def _add_compare(sub) -> None:
    compare = _command(
        sub,
        "compare",
        _compare,
        "two results directories side by side",
        "mjx-reach compare results/literal results/paper --out cmp --label-a literal",
    )
    compare.add_argument("a", help="first results directory")
    compare.add_argument("b", help="second results directory")
    compare.add_argument("--out", required=True, help="directory for comparison.md")
    compare.add_argument("--label-a", default="A", help="name of the first in the tables")
    compare.add_argument("--label-b", default="B", help="name of the second in the tables")


def _add_world_search(sub) -> None:
    search = _command(
        sub,
        "world-search",
        _world_search,
        "the world search's report: the map, the best worlds, the confirmation apart",
        "mjx-reach world-search results/world_search --three results/world_search_three "
        "--confirm results/world_search_confirm --out docs/results/world_search",
        "Reads result directories of sweeps whose variants are worlds (sweeps/world_search*\n"
        ".toml: own conditions h_a, h_b, h_c moved by each variant's angles) and writes the\n"
        "per-seed rows, the world table (k/n with Wilson intervals), the map and report.md.\n"
        "With --mechanism WORLD, re-runs that world's saved 1E agents (policy field, test\n"
        "along the arc between the pair).",
    )
    search.add_argument("search", nargs="+", help="the search's results directories")
    search.add_argument("--three", nargs="*", default=[], help="three-handle search directories")
    search.add_argument("--confirm", nargs="*", default=[], help="confirmation directories")
    search.add_argument(
        "--confirm-three", nargs="*", default=[], help="three-handle confirmation directories"
    )
    search.add_argument(
        "--table1", nargs="*", default=[], help="Table 1's one-handle run in the named world"
    )
    search.add_argument("--mechanism", help="a world whose saved 1E agents to re-run")
    search.add_argument(
        "--mechanism-dir", help="the directory with that world's agents (default: the first search)"
    )
    search.add_argument("--out", required=True, help="directory for report.md and the tables")


def _world_search(args: argparse.Namespace) -> int:
    from mjx_reach.analysis import world_search
    from mjx_reach.sweep import ResultsError
    from mjx_reach.trained.agents import AgentError

    try:
        path = world_search.build(
            args.search,
            args.out,
            three=args.three,
            confirm=args.confirm,
            confirm_three=args.confirm_three,
            mechanism=args.mechanism,
            mechanism_dir=args.mechanism_dir or (args.search[0] if args.mechanism else None),
            table1=args.table1,
        )
    except (ResultsError, AgentError, world_search.SearchError) as err:
        return _fail(str(err))
    print(f"world search -> {path}")
    return 0


def _one_cell_arguments(parser, experiment: str, seconds: float, seconds_help: str) -> None:
    parser.add_argument(
        "--experiment",
        default=experiment,
        help="one, two, three, or conditions joined by commas (left,right)",
    )
    parser.add_argument("--experts", type=int, default=4, help="number of experts")
    parser.add_argument(
        "--gating",
        default="rank",
        help="gating kind: rank, softmax, top_k, noisy_top_k, winner_take_all, "
        "annealed_softmax, gumbel_softmax, or a --plugin's gate",
    )
    parser.add_argument(
        "--plugin",
        action="append",
        metavar="FILE",
        help="a Python file registering gates of its own (repeatable)",
    )
    parser.add_argument("--seconds", type=float, default=seconds, help=seconds_help)
    parser.add_argument(
        "--window-steps", type=int, default=1000, help="control steps per log window"
    )
    parser.add_argument("--seed", type=int, default=0, help="the replicate's seed")
    parser.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="set a parameter, e.g. --set eta_actor_gate=1.0 or --set noise_reading=literal"
        " (repeatable)",
    )


def _add_train(sub) -> None:
    train = _command(
        sub,
        "train",
        _train,
        "train one replicate (a one-cell sweep) and print its test success",
        "mjx-reach train --experiment two --experts 4 --seconds 2000",
    )
    _one_cell_arguments(train, "one", 500.0, "simulated seconds of training")
    train.add_argument("--out", default=None, help="results directory (default: a temporary one)")
    train.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    train.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_diagnose(sub) -> None:
    diagnose = _command(
        sub,
        "diagnose",
        _diagnose,
        "trace one replicate's first steps: actor gates, potentials, distances",
        "mjx-reach diagnose --experiment two --seed 0 --steps 4000",
    )
    _one_cell_arguments(diagnose, "two", 8000.0, "length of the run being diagnosed (s)")
    diagnose.add_argument("--steps", type=int, default=4000, help="control steps to trace")
    diagnose.add_argument("--block", type=int, default=500, help="steps per summary row")
    diagnose.add_argument("--csv", default=None, help="also write the table to this CSV file")


def _add_bench(sub) -> None:
    bench = _command(
        sub,
        "bench",
        _bench,
        "benchmark: training throughput against the CPU peer, floor kernel, compile, memory",
        "mjx-reach bench --out docs/bench",
    )
    bench.add_argument("--quick", action="store_true", help="reduced version (about a minute)")
    bench.add_argument("--out", default=None, help="directory for bench.json and bench.txt")
    bench.add_argument(
        "--sweep",
        default=None,
        help="also time this sweep file end to end, before and after the runner's chunks",
    )
    bench.add_argument(
        "--sweep-only",
        action="store_true",
        help="with --sweep: only that (sweep.json, sweep.txt)",
    )
    bench.add_argument(
        "--suite",
        action="store_true",
        help="instead: time `make test` on a fresh clone of HEAD with an empty JAX cache, "
        "install apart (suite.json, suite.txt)",
    )
    bench.add_argument(
        "--before",
        default=None,
        metavar="REF",
        help="with --suite: first time the same on a fresh clone of REF, in the same run "
        "(this machine's speed drifts from hour to hour)",
    )
    bench.add_argument("--experts", type=int, default=4, help="number of experts")
    bench.add_argument(
        "--profile",
        action="store_true",
        help="instead: profile one training window and charge its time to the step's parts "
        "(solver, physics, agent, perception, draws, loop) and ops (profile.json, profile.txt)",
    )
    bench.add_argument("--batch", type=int, default=64, help="with --profile: replicates")


def _add_rollout(sub) -> None:
    rollout = _command(
        sub,
        "rollout",
        _rollout,
        "random-EP rollout of the world alone (physics throughput)",
        "mjx-reach rollout --batch 64 --steps 400",
    )
    rollout.add_argument("--batch", type=int, default=64, help="replicates")
    rollout.add_argument("--steps", type=int, default=400, help="control steps")
    rollout.add_argument("--seed", type=int, default=0, help="random seed")
    rollout.add_argument(
        "--contact-mode",
        choices=("geometric", "mjx"),
        default="geometric",
        help="touch detection by distances (geometric) or MJX contacts",
    )


def _add_test(sub) -> None:
    test = _command(
        sub,
        "test",
        _test,
        "re-test saved agents: the noise-free grid test on any condition and knock-out",
        "mjx-reach test results/worlds --conditions left,a150 --knockout none,actor:top "
        "--out retest.parquet",
        "Loads the agents a sweep saved (DIR/agents/) and runs the grid test of\n"
        "docs/model.md section 7: on the cells' trained conditions, or on named ones\n"
        "(left, centre, right, a sweep's own) or angles around the cup (a150), with\n"
        "experts knocked out (NETWORK:top or NETWORK:E, NETWORK = actor, critic, both).",
    )
    test.add_argument("results", help="results directory of a sweep that saved its agents")
    test.add_argument("--cells", nargs="+", help="cell ids (default: every cell)")
    test.add_argument("--conditions", nargs="+", help="conditions (default: the trained ones)")
    test.add_argument(
        "--knockout", nargs="+", help="knock-outs: none, actor:top, critic:1, both:top ..."
    )
    test.add_argument("--window", type=int, help="test the snapshots after this window")
    test.add_argument("--out", required=True, help="the table to write (.parquet)")


def _add_watch(sub) -> None:
    watch = _command(
        sub,
        "watch",
        _watch,
        "render a saved agent reaching, with its gates, to a video",
        "mjx-reach watch results/smoke --cell 1a2b3c4d5e6f7a8b --condition right --out r.mp4",
        "Noise-free trials from test-grid starts, rendered by MuJoCo headless (EGL, else\n"
        "OSMesa; where neither works, drawn in 2-D with matplotlib, said in one line), the\n"
        "actor and critic gates as bars beside the arm, the time and each trial's outcome.",
    )
    watch.add_argument("results", help="results directory of a sweep that saved its agents")
    watch.add_argument("--cell", required=True, help="cell id (cells.parquet)")
    watch.add_argument("--condition", required=True, help="a condition name, or an angle a150")
    watch.add_argument("--starts", type=int, default=4, help="trials, from spread grid starts")
    watch.add_argument("--snapshot", type=int, help="watch the snapshot after this window")
    watch.add_argument("--fps", type=int, default=20, help="frames per second (20 = real time)")
    watch.add_argument("--out", required=True, help="the video to write (.mp4 or .gif)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mjx-reach",
        description=DESCRIPTION,
        epilog=(
            "examples:\n  mjx-reach demo\n  mjx-reach sweep sweeps/paper.toml --out results/paper"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--devices",
        type=int,
        default=None,
        help="CPU devices to shard over (default: one per core)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (
        _add_demo,
        _add_sweep,
        _add_status,
        _add_report,
        _add_export,
        _add_compare,
        _add_world_search,
        _add_train,
        _add_diagnose,
        _add_bench,
        _add_rollout,
        _add_test,
        _add_watch,
    ):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv  # as typed: the command a stopped sweep prints to resume it
    from mjx_reach.training.devices import configure_cpu_devices

    configure_cpu_devices(args.devices)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as err:  # Ctrl-C outside a sweep (a report, a benchmark)
        from mjx_reach.core.interrupt import signal_name

        signum = getattr(err, "signum", 2)  # an Interrupted carries its signal
        print(f"mjx-reach {args.command}: interrupted by {signal_name(signum)}", file=sys.stderr)
        return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
