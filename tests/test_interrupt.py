"""SIGINT (Ctrl-C) and SIGTERM (a scheduler's notice) stop a sweep at its next safe point:
the last checkpoint kept, one line with the command that resumes, exit 130 / 143 (issue 26).

The handler logic and the command line's path are tested in this process (no training);
real sweeps are stopped in a subprocess, on the tiny sweep of tests/test_sweep.py (the
same shapes, so the same compiled programs through the persistent cache) with 8 windows
per batch, so that the signal lands well before the batch ends."""

import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import pytest
from test_sweep import assert_same_results, run_sweep, write_spec

from mjx_reach.cli import main as cli_main
from mjx_reach.core import interrupt
from mjx_reach.sweep import SweepRun, load_spec, status

REPO = Path(__file__).resolve().parents[1]

# The command line as a user's shell starts it: SIGINT at its default even where this
# test process inherited it ignored (a job a script started in the background), since
# a sweep leaves an ignored signal ignored.
CLI = [
    sys.executable,
    "-c",
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from mjx_reach.cli import main; sys.exit(main(sys.argv[1:]))",
]
LINE = re.compile(r"^tiny: interrupted by (SIG\w+) after (\d+)/8 cells; resume with: (.+)$")


# ------------------------------------------------------------------ the handlers
# Python sets and runs signal handlers only in the main thread (pytest-xdist runs tests
# there too).
main_thread_only = pytest.mark.skipif(
    threading.current_thread() is not threading.main_thread(), reason="needs the main thread"
)


def _handlers():
    return {s: signal.getsignal(s) for s in interrupt.SIGNALS}


def _deliver(signum: int) -> None:
    """Send ``signum`` to this process and let Python run its handler."""
    os.kill(os.getpid(), signum)
    deadline = time.time() + 5
    while interrupt.requested() is None and time.time() < deadline:
        time.sleep(0.001)


@main_thread_only
@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_the_first_signal_is_noted_and_the_handlers_put_back(signum, code):
    before = _handlers()
    with interrupt.stop_on_signals():
        assert all(h is interrupt._handler for h in _handlers().values())
        interrupt.check()  # nothing asked yet
        _deliver(signum)  # noted, not raised (SIGINT raises no KeyboardInterrupt here)
        assert interrupt.requested() == signum
        # a second signal would end the process at once: the default actions are back
        assert all(h is signal.SIG_DFL for h in _handlers().values())
        with pytest.raises(interrupt.Interrupted) as stopped:
            interrupt.check()
        assert stopped.value.signum == signum and stopped.value.exit_code == code
        assert str(stopped.value) == f"interrupted by {signal.Signals(signum).name}"
    assert _handlers() == before and interrupt.requested() is None
    interrupt.check()


@main_thread_only
def test_handlers_come_back_when_the_block_raises():
    before = _handlers()
    with pytest.raises(RuntimeError), interrupt.stop_on_signals():
        raise RuntimeError("boom")
    assert _handlers() == before and interrupt.requested() is None


@main_thread_only
def test_a_custom_handler_and_an_ignored_signal_are_kept():
    seen = []
    old_term = signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
    old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        custom = signal.getsignal(signal.SIGTERM)
        with interrupt.stop_on_signals():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # left ignored
            assert signal.getsignal(signal.SIGTERM) is interrupt._handler
        assert signal.getsignal(signal.SIGTERM) is custom
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert not seen
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)


@main_thread_only
def test_nothing_is_installed_outside_the_main_thread_or_inside_another_block():
    before = _handlers()
    errors, inside = [], []

    def worker():
        try:
            with interrupt.stop_on_signals():
                inside.append(_handlers())
        except Exception as err:  # pragma: no cover - the failure being tested for
            errors.append(err)

    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert not errors and inside == [before]
    with interrupt.stop_on_signals():
        with interrupt.stop_on_signals():  # nested: the outer block owns the signals
            _deliver(signal.SIGTERM)
        assert interrupt.requested() == signal.SIGTERM  # not cleared by the inner block
    assert _handlers() == before and interrupt.requested() is None


def test_the_stop_file_passes_a_signal_to_other_processes(tmp_path):
    from mjx_reach.sweep import store

    assert store.stop_requested(tmp_path) is None
    store.request_stop(tmp_path, signal.SIGTERM)
    assert store.stop_requested(tmp_path) == signal.SIGTERM
    store.clear_stop(tmp_path)
    store.clear_stop(tmp_path)  # twice: nothing to remove is fine
    assert store.stop_requested(tmp_path) is None


# ------------------------------------------------------------------ the command line
@main_thread_only
def test_the_command_line_prints_one_line_and_exits_143(tmp_path, monkeypatch, capsys):
    """A SIGTERM during the first batch (a stand-in for the runner, which trains nothing)
    stops the sweep before the second: one line, the resume command, 143, and the
    manifest says so."""
    from mjx_reach.sweep import runner

    spec = write_spec(tmp_path)
    out = tmp_path / "out"
    ran = []

    def first_batch_then_sigterm(batch, *args, **kwargs):
        ran.append(batch.batch_id)
        _deliver(signal.SIGTERM)

    monkeypatch.setattr(runner, "run_batch", first_batch_then_sigterm)
    argv = ["--devices", "2", "sweep", str(spec), "--out", str(out), "--quiet"]
    assert cli_main(argv) == 143
    assert len(ran) == 1 and interrupt.requested() is None
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"tiny: interrupted by SIGTERM after 0/8 cells; resume with: "
        f"{shlex.join(['mjx-reach', *argv, '--resume'])}"
    ]
    assert status(out)["status"] == "interrupted" and not status(out)["running"]

    # resumed and stopped again: --resume, given already, is not repeated
    assert cli_main([*argv, "--resume"]) == 143
    assert capsys.readouterr().err.splitlines() == [
        f"tiny: interrupted by SIGTERM after 0/8 cells; resume with: "
        f"{shlex.join(['mjx-reach', *argv, '--resume'])}"
    ]


def test_ctrl_c_outside_a_sweep_is_one_line(tmp_path, monkeypatch, capsys):
    """A KeyboardInterrupt that no safe point turned into a clean stop (here from a
    command's own code) is one line and 130, not a traceback."""
    from mjx_reach import cli

    def ctrl_c(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_status", ctrl_c)
    assert cli_main(["status", str(tmp_path)]) == 130
    assert capsys.readouterr().err.splitlines() == ["mjx-reach status: interrupted by SIGINT"]


@main_thread_only
def test_an_interrupted_run_records_it_in_the_manifest(tmp_path):
    spec_path = write_spec(tmp_path)
    out = tmp_path / "out"
    run = SweepRun(load_spec(spec_path), spec_path.read_text(), out)
    with interrupt.stop_on_signals(), pytest.raises(interrupt.Interrupted):
        _deliver(signal.SIGINT)
        run.run(progress=False)
    assert run.cells_done() == 0 and status(out)["status"] == "interrupted"


# ------------------------------------------------------------------ real sweeps
def _start(spec: Path, out: Path, *options: str) -> tuple[subprocess.Popen, list[str]]:
    argv = ["--devices", "2", "sweep", str(spec), "--out", str(out), *options]
    proc = subprocess.Popen(
        [*CLI, *argv], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    return proc, argv


def _stop_after_first_checkpoint(proc: subprocess.Popen, out: Path, signum: int):
    checkpoints = out / "checkpoints"
    deadline = time.time() + 600  # a cold compilation cache: minutes
    while time.time() < deadline and proc.poll() is None:
        if checkpoints.exists() and any(checkpoints.glob("*.npz")):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep ended before its first checkpoint"
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=300)
    return proc.returncode, stdout, stderr


def _checked_checkpoints(spec_path: Path, out: Path) -> list:
    """The checkpoints on disk, each restored against the carry a resume will build: the
    latest file, whole, with one entry per window run in every metric's history."""
    from mjx_reach.sweep import checkpoint, plan, store
    from mjx_reach.sweep.runner import HISTORY_NAMES
    from mjx_reach.training.train import Trainer

    spec = load_spec(spec_path)
    out_list = []
    for batch in plan.plan_batches(spec):
        path = store.checkpoint_path(out, batch.batch_id)
        if not path.exists():
            continue
        trainer = Trainer(batch.train_config(plan.max_trial_seconds(spec)))
        inputs = plan.batch_inputs(batch, 2, trainer.world)
        template = jax.eval_shape(jax.vmap(trainer.init), *inputs)
        warnings = []
        restored = checkpoint.restore(path, template, HISTORY_NAMES, warn=warnings.append)
        assert not warnings and restored.source == path  # the latest file, not the fallback
        assert len(restored.history["steps"]) == restored.next_window
        out_list.append(restored)
    return out_list


def _assert_stopped_cleanly(code, stderr, signum, argv, out, spec):
    assert code == 128 + signum, stderr[-3000:]
    assert "Traceback" not in stderr
    lines = [line for line in stderr.replace("\r", "\n").splitlines() if "resume" in line]
    assert len(lines) == 1, stderr[-3000:]
    match = LINE.match(lines[0])
    assert match, lines[0]
    name, cells, command = match.groups()
    assert name == signal.Signals(signum).name and cells == "0"  # stopped in batch 1
    assert command == shlex.join(["mjx-reach", *argv, "--resume"])
    assert not list(out.rglob("*.tmp"))  # nothing half-written
    assert status(out)["status"] == "interrupted" and not status(out)["running"]
    (restored,) = _checked_checkpoints(spec, out)
    # stopped after the window running when the signal came (the first checkpoint was
    # after window 2), checkpointed there, the batch unfinished
    assert 3 <= restored.next_window < 8
    return command


def test_sigint_stops_a_sweep_at_a_checkpoint(tmp_path):
    spec = write_spec(tmp_path, seconds=40.0)
    out = tmp_path / "out"
    proc, argv = _start(spec, out)  # with the progress bar, as at a terminal
    code, _, stderr = _stop_after_first_checkpoint(proc, out, signal.SIGINT)
    _assert_stopped_cleanly(code, stderr, signal.SIGINT, argv, out, spec)


@pytest.mark.slow  # the whole tiny sweep twice more: the resumed run and the reference
def test_sigterm_then_the_printed_command_equals_an_uninterrupted_run(tmp_path):
    spec = write_spec(tmp_path, seconds=40.0)
    out = tmp_path / "out"
    proc, argv = _start(spec, out, "--quiet")
    code, _, stderr = _stop_after_first_checkpoint(proc, out, signal.SIGTERM)
    command = _assert_stopped_cleanly(code, stderr, signal.SIGTERM, argv, out, spec)
    words = shlex.split(command)
    assert words[0] == "mjx-reach"
    resumed = subprocess.run([*CLI, *words[1:]], cwd=REPO, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert status(out)["status"] == "complete" and status(out)["cells_done"] == 8
    assert not any((out / "checkpoints").glob("*.npz"))
    reference = tmp_path / "reference"
    run_sweep(spec, reference)
    assert_same_results(reference, out, exact=True)


@main_thread_only
@pytest.mark.slow  # a local Dask cluster whose workers compile the batch again
def test_dask_executor_stops_at_the_workers_next_window(tmp_path, capfd):
    """SIGINT during a Dask sweep: the workers (which ignore the signal, though a
    terminal's Ctrl-C reaches them too) checkpoint their batches after the current window
    and stop: every checkpoint whole, no traceback."""
    pytest.importorskip("distributed")
    spec = write_spec(tmp_path, seconds=40.0)
    out = tmp_path / "dask"
    run = SweepRun(load_spec(spec), spec.read_text(), out)

    def ctrl_c_after_a_checkpoint():
        while not any(out.glob("checkpoints/*.npz")):
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=ctrl_c_after_a_checkpoint, daemon=True).start()
    with interrupt.stop_on_signals(), pytest.raises(interrupt.Interrupted) as stopped:
        run.run(executor="dask", progress=False, worker_devices=2)
    assert stopped.value.exit_code == 130
    assert status(out)["status"] == "interrupted" and not status(out)["running"]
    assert not list(out.rglob("*.tmp")) and not (out / ".stop").exists()
    restored = _checked_checkpoints(spec, out)
    assert len(restored) + run.cells_done() // 4 == 2  # each batch checkpointed or done
    assert all(1 <= r.next_window < 8 for r in restored)  # where each was when told
    err = capfd.readouterr().err
    assert "Traceback" not in err, err
