"""Executing a sweep: the results directory's life cycle around the batches, run in this
process (``local``) or as Dask tasks (``dask``), one task per batch.

Both executors share everything but the loop over batches: the directory is validated and
locked, the manifest and the planned cells table are written, every finished batch's
shard is merged into the top-level tables, and the manifest records the end.

Inside :func:`mjx_reach.core.interrupt.stop_on_signals` (the command line's sweeps), a
SIGINT or SIGTERM stops the sweep at the next safe point (after the current window, with a
checkpoint; between batches; for Dask, every running batch after its current window, the
queued ones not started): the manifest says ``interrupted`` and
:class:`~mjx_reach.core.interrupt.Interrupted` propagates to the caller.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import platform
import signal
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import jax
from tqdm.auto import tqdm

from mjx_reach.core import interrupt
from mjx_reach.core.atomic import atomic_write_json
from mjx_reach.core.provenance import code_version, describe, same_code
from mjx_reach.sweep import plan, runner, store, tables
from mjx_reach.sweep.spec import SweepSpec, default_settings

EXECUTORS = ("local", "dask")


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def environment() -> dict:
    return {
        "code": code_version(),
        "versions": {
            name: _version(name)
            for name in ("mjx-reach", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy")
        },
        "python": platform.python_version(),
        "host": platform.node(),
        "devices": [str(d) for d in jax.local_devices()],
        "platform": jax.default_backend(),
    }


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


class SweepRun:
    """One invocation of ``mjx-reach sweep`` on a results directory."""

    def __init__(
        self,
        spec: SweepSpec,
        spec_text: str,
        directory: Path,
        resume: bool = False,
        devices: list | None = None,
        allow_mixed_code: bool = False,
    ):
        self.devices = devices
        self.allow_mixed_code = allow_mixed_code
        self.code = code_version()
        self.spec = spec
        self.spec_text = spec_text
        self.directory = Path(directory)
        self.resume = resume
        self.batches = plan.plan_batches(spec)
        self.cells = tables.cells_frame(spec, self.batches)

    # ---------------------------------------------------------------- checks
    def check_directory(self) -> dict | None:
        """Refuse what would clobber results (and a sweep whose ``init_from`` agents do not
        fit its cells); returns the old manifest on resume."""
        d = self.directory
        if self.spec.init_from is not None:
            from mjx_reach.sweep.init import check_sources

            if Path(self.spec.init_from).resolve() == d.resolve():
                raise store.ResultsError(f"{d}: init_from names the results directory itself")
            check_sources(self.spec)
        if d.exists() and not d.is_dir():
            raise store.ResultsError(f"{d}: exists and is not a directory")
        if store.is_locked(d):
            raise store.ResultsError(f"{d}: in use by another sweep; wait for it or choose --out")
        has_manifest = (d / store.MANIFEST).exists()
        if not self.resume:
            if d.exists() and any(d.iterdir()):
                raise store.ResultsError(
                    f"{d}: not empty; use --resume to continue the sweep there, or choose --out"
                )
            return None
        if not has_manifest:
            if d.exists() and any(p.name != ".lock" for p in d.iterdir()):
                raise store.ResultsError(f"{d}: not an mjx-reach results directory")
            return None
        manifest = store.read_manifest(d)
        if manifest.get("spec_digest") != self.spec.digest():
            raise store.ResultsError(
                f"{d}: holds results of a different sweep spec "
                f"({manifest.get('spec', {}).get('name')!r}); --resume needs the same spec"
            )
        old_code = manifest.get("environment", {}).get("code")
        if not same_code(old_code, self.code) and not self.allow_mixed_code:
            raise store.ResultsError(
                f"{d}: trained at {describe(old_code)}, this is {describe(self.code)}; resuming "
                "would mix two versions of the code (rerun into a new --out, or pass "
                "--allow-mixed-code to continue and record the mix)"
            )
        return manifest

    def manifest(self, started: float, ended: float | None, status: str, old=None) -> dict:
        first = (old or {}).get("started_at", _iso(started))
        history = list((old or {}).get("code_history") or [])
        if old and not history:  # a manifest from before the code history was kept
            history = [{"code": old.get("environment", {}).get("code"), "started_at": first}]
        invocation = {"code": self.code, "started_at": _iso(started)}
        if not history or history[-1] != invocation:
            history.append(invocation)
        environment_now = environment()
        environment_now["code"] = self.code
        return {
            "format": "mjx-reach-results",
            "format_version": store.FORMAT_VERSION,
            "spec": self.spec.model_dump(mode="json"),
            "spec_text": self.spec_text,
            "spec_digest": self.spec.digest(),
            "status": status,
            "started_at": first,
            "resumed_at": _iso(started) if old else None,
            "ended_at": _iso(ended) if ended else None,
            "environment": environment_now,
            "code_history": history,
            "mixed_code": len({json.dumps(h["code"], sort_keys=True) for h in history}) > 1,
            "batch_code": store.batch_codes(self.directory, [b.batch_id for b in self.batches]),
            "cell_ids": [c.cell_id for c in self.spec.cells()],
            "resolved": {c.cell_id: c.resolved() for c in self.spec.cells()},
            "defaults": default_settings(),
            "batches": {b.batch_id: [c.cell_id for c in b.cells] for b in self.batches},
            "replicate_steps_total": sum(b.replicate_steps for b in self.batches),
        }

    def cells_done(self) -> int:
        """Cells of the batches whose shards are complete."""
        return sum(
            len(b.cells) for b in self.batches if store.shard_done(self.directory, b.batch_id)
        )

    # ---------------------------------------------------------------- running
    def run(
        self,
        executor: str = "local",
        scheduler: str | None = None,
        progress: bool = True,
        worker_devices: int = 1,
    ) -> dict:
        """Run every unfinished batch; returns the row counts of the tables.

        ``worker_devices``: CPU devices per worker of the local Dask cluster that the
        ``dask`` executor starts when no ``scheduler`` is given."""
        if executor not in EXECUTORS:
            raise ValueError(f"unknown executor {executor!r}; use one of {EXECUTORS}")
        old = self.check_directory()
        self.directory.mkdir(parents=True, exist_ok=True)
        with store.exclusive_lock(self.directory):
            store.clear_stop(self.directory)  # left by a Dask sweep killed while stopping
            started = time.time()
            atomic_write_json(
                self.directory / store.MANIFEST, self.manifest(started, None, "running", old)
            )
            batch_ids = [b.batch_id for b in self.batches]
            store.assemble(self.directory, self.cells, batch_ids)
            todo = [b for b in self.batches if not store.shard_done(self.directory, b.batch_id)]
            total = sum(b.replicate_steps for b in self.batches)
            done_steps = total - sum(b.replicate_steps for b in todo)
            bar = tqdm(
                total=total,
                initial=done_steps,
                unit="rs",
                unit_scale=True,
                desc=f"{self.spec.name}",
                disable=not progress,
                dynamic_ncols=True,
            )
            tracker = _ProgressFile(self.directory, total, done_steps, bar)
            try:
                if executor == "local":
                    for batch in todo:
                        interrupt.check()  # a safe point: between batches
                        runner.run_batch(
                            batch, self.spec, self.directory, progress=tracker, devices=self.devices
                        )
                        store.assemble(self.directory, self.cells, batch_ids)
                else:
                    _run_dask(self, todo, scheduler, tracker, batch_ids, worker_devices)
            except interrupt.Interrupted:
                atomic_write_json(
                    self.directory / store.MANIFEST,
                    self.manifest(started, None, "interrupted", old),
                )
                tracker.finish()
                raise
            finally:
                bar.close()
            counts = store.assemble(self.directory, self.cells, batch_ids)
            ended = time.time()
            atomic_write_json(
                self.directory / store.MANIFEST, self.manifest(started, ended, "complete", old)
            )
            tracker.finish()
            return counts


class _ProgressFile:
    """Feeds the tqdm bar and keeps ``progress.json`` current for ``mjx-reach status``."""

    def __init__(self, directory: Path, total: int, done: int, bar):
        self.directory, self.total, self.done, self.bar = directory, total, done, bar
        self.session_start, self.session_done = time.time(), 0
        self._last_write = 0.0
        self._write()

    def __call__(self, steps: int) -> None:
        self.done += steps
        self.session_done += steps
        self.bar.update(steps)
        elapsed = time.time() - self.session_start
        if elapsed > 0:
            self.bar.set_postfix_str(f"{self.session_done / elapsed:,.0f} replicate-steps/s")
        if time.time() - self._last_write > 1.0:
            self._write()

    def restored(self, steps: int) -> None:
        """Steps a resumed batch had done before its checkpoint: done, but not at this
        session's rate."""
        self.done += steps
        self.bar.update(steps)

    def _write(self) -> None:
        elapsed = time.time() - self.session_start
        rate = self.session_done / elapsed if elapsed > 0 and self.session_done else None
        remaining = self.total - self.done
        atomic_write_json(
            self.directory / "progress.json",
            {
                "replicate_steps_done": self.done,
                "replicate_steps_total": self.total,
                "rate_replicate_steps_per_s": rate,
                "eta_seconds": remaining / rate if rate else None,
                "updated_at": time.time(),
                "pid": os.getpid(),
            },
        )
        self._last_write = time.time()

    def finish(self) -> None:
        self._write()


# ---------------------------------------------------------------- dask
def _dask_task(batch: plan.Batch, spec: SweepSpec, directory: str) -> str | None:
    """A Dask task: one batch, written to its shard by the worker (on its local devices;
    on a CPU worker, ``$MJX_REACH_CPU_DEVICES`` of them). ``None`` when the sweep was
    stopped (:func:`mjx_reach.sweep.store.request_stop`) before the batch ended: then it
    is checkpointed, or was never started."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    from mjx_reach.training.devices import configure_cpu_devices

    configure_cpu_devices()
    from mjx_reach.sweep.spec import load_plugins

    load_plugins(spec.plugins, spec.source)  # a worker process has not run them yet
    path = Path(directory)
    if store.stop_requested(path) is not None:
        return None
    try:
        runner.run_batch(batch, spec, path, stop=lambda: store.stop_requested(path))
    except interrupt.Interrupted:
        return None
    return batch.batch_id


def _run_dask(
    run: SweepRun,
    todo,
    scheduler: str | None,
    tracker: Callable,
    batch_ids,
    worker_devices: int = 1,
) -> None:
    try:
        from distributed import Client, LocalCluster, wait
    except ImportError as err:  # pragma: no cover - dask is an optional extra
        raise store.ResultsError("the dask executor needs `pip install mjx-reach[dask]`") from err
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        # Ctrl-C reaches every process of the terminal's foreground group and a
        # scheduler's SIGTERM every process of the job: the workers would die of them at
        # once (tracebacks, half-done windows). Started while both are ignored, they
        # inherit that (Python keeps an inherited SIG_IGN) and stop when this process
        # tells them to (below), or exit with it (a Dask worker watches its parent).
        with _signals_ignored():
            cluster = LocalCluster(
                n_workers=min(os.cpu_count() or 1, max(len(todo), 1)),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                env={
                    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
                    "MJX_REACH_CPU_DEVICES": str(worker_devices),
                },
            )
        client = Client(cluster)
    stopping = None
    try:
        pending = {
            client.submit(
                _dask_task, b, run.spec, str(run.directory), pure=False, key=b.batch_id
            ): b
            for b in todo
        }
        while pending:
            # Waits of a second, so that a signal is passed on within one.
            try:
                finished = wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                finished = set()
            for future in finished:
                batch = pending.pop(future)
                if future.result() is None:  # (re-raises a worker's error here)
                    continue  # stopped: checkpointed, or never started
                tracker(batch.replicate_steps)
                store.assemble(run.directory, run.cells, batch_ids)
            if stopping is None and interrupt.requested() is not None:
                # Every running batch checkpoints at the end of its window and the queued
                # ones return at once; this process waits for them (holding the lock) so
                # that nothing writes to the directory once it has stopped.
                stopping = interrupt.requested()
                store.request_stop(run.directory, stopping)
        if stopping is not None:
            raise interrupt.Interrupted(stopping)
    finally:
        if stopping is not None:
            store.clear_stop(run.directory)
        # After a stop, a worker slow to close (a loaded host) is killed, and the nanny
        # (in this process) says so: noise after the stop's one line.
        with _log_level("distributed", logging.ERROR if stopping is not None else None):
            client.close()
            if cluster is not None:
                cluster.close()


@contextlib.contextmanager
def _log_level(name: str, level: int | None):
    """Logger ``name`` at ``level`` in the block (``None``: unchanged)."""
    logger = logging.getLogger(name)
    before = logger.level
    if level is not None:
        logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(before)


@contextlib.contextmanager
def _signals_ignored():
    """SIGINT and SIGTERM ignored in the block (in the main thread; elsewhere nothing
    changes), the previous handlers put back after. A signal in the block is lost."""
    before = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            before[s] = signal.signal(s, signal.SIG_IGN)
    except ValueError:  # not the main thread: the signals are not ours to change
        pass
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


def status(directory: Path) -> dict:
    """Cells done / total and the ETA of a results directory."""
    directory = Path(directory)
    manifest = store.read_manifest(directory)
    batches = manifest["batches"]
    done_cells = sum(len(cells) for b, cells in batches.items() if store.shard_done(directory, b))
    total_cells = len(manifest["cell_ids"])
    progress_path = directory / "progress.json"
    progress = {}
    if progress_path.exists():
        progress = json.loads(progress_path.read_text())
    cells = store.read_table(directory, "cells")
    diverged = int((cells["status"] == "diverged").sum()) if "status" in cells else 0
    return {
        "name": manifest["spec"]["name"],
        "status": manifest["status"],
        "running": store.is_locked(directory),
        "cells_done": done_cells,
        "cells_total": total_cells,
        "diverged": diverged,
        "replicate_steps_done": progress.get("replicate_steps_done"),
        "replicate_steps_total": manifest.get("replicate_steps_total"),
        "eta_seconds": progress.get("eta_seconds") if store.is_locked(directory) else None,
        "started_at": manifest.get("started_at"),
        "ended_at": manifest.get("ended_at"),
    }
