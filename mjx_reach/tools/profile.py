"""``mjx-reach bench --profile``: where a training step's time goes, per part and per op.

One window of the training loop (``Trainer.run_window``, ``jit(vmap)`` over ``batch``
replicates on one device, the carry donated, as the sweep runner runs it) is run under
JAX's profiler. XLA:CPU records every executed thunk (a fusion, a dot, a copy, a loop) by
the name of its HLO instruction; the compiled program's text maps each name to its
metadata, whose ``op_name`` carries the ``jax.named_scope`` of the control step's parts
(``training.train.SCOPE_*``) and MJX's own function names. Each executed thunk is charged
to one part:

- ``world: constraint solver, line search`` and ``world: constraint solver, Newton step``:
  MJX's ``solver.solve`` (the joint limits' Newton iterations and, inside each, its zoom
  line search: ``while`` loops that run until every replicate of the batch has converged);
- ``world: rest of the physics``: the rest of the substeps (kinematics, inertia,
  actuation, integration), the touch checks, the end-of-step kinematics;
- ``agent``, ``perception``, ``draws`` (the window's random draws, made at its start);
- ``loop and metrics``: everything else (the scan's bookkeeping, the trial resets'
  selects, the window's sums).

A profiler adds a fixed cost to every thunk it records, so the shares it reports weigh
small thunks more than they cost unprofiled; the thunk counts per control step are exact.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import re
import tempfile
import time

PARTS = (
    "world: constraint solver, line search",
    "world: constraint solver, Newton step",
    "world: rest of the physics",
    "agent",
    "perception",
    "draws",
    "loop and metrics",
)

_INSTRUCTION = re.compile(r"^\s+(?:ROOT )?%([\w.\-]+) = ")
_OP_NAME = re.compile(r'op_name="([^"]*)"')


def part_of(op_name: str) -> str:
    """The part (one of ``PARTS``) an op belongs to, from its metadata's ``op_name``."""
    from mjx_reach.training.train import SCOPE_AGENT, SCOPE_DRAWS, SCOPE_PERCEPTION, SCOPE_WORLD

    path = op_name.split("/")
    if "solve" in path:
        rest = path[path.index("solve") + 1 :]
        return PARTS[0] if rest.count("while") >= 2 else PARTS[1]
    for scope, part in (
        (SCOPE_WORLD, PARTS[2]),
        (SCOPE_AGENT, "agent"),
        (SCOPE_PERCEPTION, "perception"),
        (SCOPE_DRAWS, "draws"),
    ):
        if re.search(rf"(^|[/(]){scope}($|[/)])", op_name):
            return part
    return "loop and metrics"


def op_names(hlo_text: str) -> dict[str, str]:
    """Instruction name -> metadata ``op_name`` of a compiled program's text (every
    computation, fused ones included). An instruction XLA made without metadata (the dots
    it rewrites, copies it inserts) takes that of its first user that has one, else of its
    first operand: it is charged to the part that consumes what it computes."""
    names: dict[str, str] = {}
    operands: dict[str, list[str]] = {}
    for line in hlo_text.splitlines():
        m = _INSTRUCTION.match(line)
        if m:
            found = _OP_NAME.search(line)
            names[m.group(1)] = found.group(1) if found else ""
            head = line.split(" = ", 1)[1].split("), ", 1)[0]
            operands[m.group(1)] = re.findall(r"%([\w.\-]+)", head)
    users: dict[str, list[str]] = {}
    for name, inputs in operands.items():
        for o in inputs:
            users.setdefault(o, []).append(name)
    for _ in range(4):  # chains of instructions without metadata
        for name, op_name in names.items():
            if not op_name:
                near = [*users.get(name, ()), *operands[name]]
                names[name] = next((names[o] for o in near if names.get(o)), "")
    return names


def loops(hlo_text: str) -> set[str]:
    """Names of the program's ``while`` instructions (their thunks enclose their bodies'
    thunks, so they are not charged themselves)."""
    return set(re.findall(r"^\s+(?:ROOT )?%([\w.\-]+) = [^\n]*? while\(", hlo_text, re.M))


def attribute(events: list[dict], hlo_text: str, control_steps: int) -> dict:
    """Time (ms) and thunks per control step of each part, from a trace's events."""
    names, whiles = op_names(hlo_text), loops(hlo_text)
    time_ms: dict[str, float] = collections.defaultdict(float)
    thunks: collections.Counter = collections.Counter()
    per_op: dict[tuple[str, str], float] = collections.defaultdict(float)
    per_scope: collections.Counter = collections.Counter()
    for event in events:
        name = event.get("name")
        if event.get("ph") != "X" or name not in names or name in whiles:
            continue
        part = part_of(names[name])
        time_ms[part] += event.get("dur", 0.0) / 1e3
        thunks[part] += 1
        per_op[(part, name)] += event.get("dur", 0.0) / 1e3
        per_scope[(part, _scope_of(names[name]) if names[name] else name)] += 1
    total = sum(time_ms.values()) or float("nan")
    return {
        "parts": [
            {
                "part": part,
                "ms": time_ms.get(part, 0.0),
                "share": time_ms.get(part, 0.0) / total,
                "thunks_per_control_step": thunks.get(part, 0) / control_steps,
            }
            for part in PARTS
        ],
        "top_ops": [
            {"part": part, "op": op, "ms": ms, "op_name": names[op]}
            for (part, op), ms in sorted(per_op.items(), key=lambda kv: -kv[1])[:25]
        ],
        "thunks_by_scope": [
            {"part": part, "scope": scope, "thunks_per_control_step": n / control_steps}
            for (part, scope), n in per_scope.most_common(30)
        ],
    }


def _scope_of(op_name: str) -> str:
    """An op's ``op_name`` without the program's name and the JAX primitive at its end:
    the functions it was traced in."""
    path = [p for p in op_name.split("/")[1:-1] if p not in ("vmap()", "closed_call", "body")]
    return "/".join(path) or "(top level)"


def profile_training(batch: int = 64, window_steps: int = 200, n_experts: int = 4) -> dict:
    """Profile one window of training at ``batch`` replicates on one device (above)."""
    import jax

    # a cached executable keeps the metadata of the program it was compiled from, which
    # need not carry today's scopes (the cache's key ignores metadata): compile afresh, and
    # leave the cache as it was for whatever runs next in this process
    cached = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        hlo_text, trace, unprofiled, profiled = _profiled_window(batch, window_steps, n_experts)
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    recorded = max(
        (sum(1 for e in events if e.get("name") == n) for n in _substep_loops(hlo_text)), default=0
    )
    result = attribute(events, hlo_text, max(recorded, 1))
    result.update(
        batch=batch,
        window_steps=window_steps,
        n_experts=n_experts,
        control_steps_recorded=recorded,
        us_per_replicate_step=1e6 * unprofiled / (batch * window_steps),
        us_per_replicate_step_profiled=1e6 * profiled / (batch * window_steps),
        thunks_in_program=len(op_names(hlo_text)),
    )
    return result


def _profiled_window(batch: int, window_steps: int, n_experts: int):
    """(the compiled window's HLO text, its profiler trace, seconds unprofiled, profiled)."""
    import jax

    from mjx_reach.tools.bench import _train_setup

    trainer, params, experiment = _train_setup(n_experts, window_steps)
    keys = jax.random.split(jax.random.key(0), batch)
    carry = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))(keys, params, experiment)
    window = jax.jit(
        jax.vmap(lambda c: trainer.run_window(c, params, experiment)[0]), donate_argnums=0
    )
    window = window.lower(carry).compile()  # the program that runs: its names are the trace's
    hlo_text = window.as_text()
    for _ in range(2):  # two warm windows
        carry = jax.block_until_ready(window(carry))
    t0 = time.perf_counter()
    carry = jax.block_until_ready(window(carry))
    unprofiled = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="mjx-reach-profile-") as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            t0 = time.perf_counter()
            carry = jax.block_until_ready(window(carry))
            profiled = time.perf_counter() - t0
        files = glob.glob(f"{trace_dir}/**/*.trace.json.gz", recursive=True)
        if not files:
            raise RuntimeError(f"the profiler wrote no trace under {trace_dir}")
        with gzip.open(files[0]) as f:
            trace = json.load(f)
    return hlo_text, trace, unprofiled, profiled


def _substep_loops(hlo_text: str) -> list[str]:
    """Names of the ``while`` instructions of ``World.step``'s substep scan: each runs once
    per control step, so their executions count the control steps a trace recorded."""
    from mjx_reach.training.train import SCOPE_WORLD

    names = op_names(hlo_text)
    return [
        w for w in loops(hlo_text) if names.get(w, "").split("/")[-2:] == [SCOPE_WORLD, "while"]
    ]


def format_profile(result: dict) -> str:
    lines = [
        f"Where a training step's time goes: batch {result['batch']} on one device, one window "
        f"of {result['window_steps']} control steps ({result['control_steps_recorded']} "
        f"recorded), {result['us_per_replicate_step']:.1f} us per replicate-step unprofiled, "
        f"{result['us_per_replicate_step_profiled']:.1f} profiled",
        f"{'part':<40} {'share':>7} {'thunks / step':>14}",
    ]
    for p in result["parts"]:
        lines.append(
            f"{p['part']:<40} {100 * p['share']:>6.1f}% {p['thunks_per_control_step']:>14.0f}"
        )
    lines.append("top ops (ms in the profiled window):")
    for op in result["top_ops"][:12]:
        lines.append(f"  {op['ms']:>8.1f}  {op['part']:<40} {op['op']}")
    return "\n".join(lines)
