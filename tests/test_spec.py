"""The sweep file's checks, one theme at a time (mjx_reach/sweep/spec.py): every bad file
is one line naming the file and the field. ``tests/test_sweep.py``'s MALFORMED table
holds the commonest cases; these are the others, asserted exactly."""

import hashlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_reach.sweep import SweepRun, load_spec
from mjx_reach.sweep.spec import SpecError
from mjx_reach.training.train import MAX_PHASES

REPO = Path(__file__).resolve().parents[1]
PHASE = "{conditions = ['left'], seconds = 50}"


def write(tmp_path: Path, body: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'name = "x"\n{body}\n')
    return path


def error(path: Path) -> str:
    """The message of the SpecError that reading ``path`` raises (one line)."""
    with pytest.raises(SpecError) as err:
        load_spec(path)
    message = str(err.value)
    assert "\n" not in message, message
    return message


def assert_refused(tmp_path: Path, body: str, field: str, words: str) -> None:
    path = write(tmp_path, body)
    assert error(path) == f"{path}: field '{field}': {words}"


# ------------------------------------------------------------------ seeds
def test_seeds(tmp_path):
    assert_refused(tmp_path, "seeds = []", "seeds", "Value error, the list of seeds is empty")


# ------------------------------------------------------------------ conditions
@pytest.mark.parametrize(
    "body, field, words",
    [
        (
            "experiments = [['left', 'right', 'left']]",
            "experiments",
            "Value error, condition repeated in ['left', 'right', 'left']",
        ),
        (
            "experiments = [[]]",
            "experiments",
            "Value error, an experiment's list of conditions is empty",
        ),
        (  # the sweep's own conditions are offered too
            "[conditions]\nfar = {angle = 150}\n[sequences.s]\n"
            "phases = [{conditions = ['far', 'up'], seconds = 50}]",
            "sequences.s.phases.0.conditions",
            "Value error, unknown condition(s) ['up']; use ['left', 'centre', 'right', 'far']",
        ),
        (
            "[conditions]\nright = {angle = 10}",
            "conditions.right",
            "'right' is one of the paper's conditions ['left', 'centre', 'right']; "
            "name yours otherwise",
        ),
        (  # -210 deg is 150 deg
            "[conditions]\nfar = {angle = 150}\nwide = {angle = -210}",
            "conditions.wide.angle",
            "conditions 'far' and 'wide' are at the same angle (-210 deg)",
        ),
    ],
)
def test_conditions(tmp_path, body, field, words):
    assert_refused(tmp_path, body, field, words)


# ------------------------------------------------------------------ sequences
@pytest.mark.parametrize(
    "body, field, words",
    [
        (
            "window_steps = 10\n[sequences.s]\nphases = [{conditions = ['left'], seconds = 1.25}]",
            "sequences.s.phases.0.seconds",
            "1.25 s is not a whole number of windows (10 steps x 0.05 s = 0.5 s): "
            "the tests at a phase's end run between windows",
        ),
        (
            "[sequences.s]\nphases = [{conditions = ['left', 'left'], seconds = 50}]",
            "sequences.s.phases.0.conditions",
            "Value error, condition repeated in ['left', 'left']",
        ),
        (
            f"[sequences.s]\nphases = [{', '.join([PHASE] * (MAX_PHASES + 1))}]",
            "sequences.s.phases",
            f"List should have at most {MAX_PHASES} items after validation, not {MAX_PHASES + 1}",
        ),
    ],
)
def test_sequences(tmp_path, body, field, words):
    assert_refused(tmp_path, body, field, words)


# ------------------------------------------------------------------ the experiment axis
def test_experiment_axis(tmp_path):
    assert_refused(
        tmp_path,
        f"experiments = ['two']\n[sequences.two]\nphases = [{PHASE}]",
        "sequences.two",
        "the name of an experiment too; give the sequence another name",
    )
    assert_refused(
        tmp_path,
        "train_seconds = 0.01\nexperiments = ['one']",
        "train_seconds",
        "0.01 s is shorter than one control period (0.05 s)",
    )
    # a sweep of sequences only never trains for train_seconds
    spec = load_spec(write(tmp_path, f"train_seconds = 0.01\n[sequences.s]\nphases = [{PHASE}]"))
    assert [c.train_seconds for c in spec.cells()] == [50.0]


# ------------------------------------------------------------------ models
@pytest.mark.parametrize(
    "body, field, words",
    [
        (
            "[models.a]\nn_experts = 4\nrank_bse = 20",
            "models.a",
            "Value error, unknown parameter 'rank_bse'",
        ),
        (  # 75 and 75.0 are one value
            "[models.a]\nn_experts = 4\nnoise_max = 75\n[models.b]\nn_experts = 4\n"
            "noise_max = 75.0",
            "models.b",
            "models 'a' and 'b' are the same model",
        ),
        (
            "n_experts = [4]\n[models.a]\nn_experts = 4",
            "models",
            "set either models or n_experts, not both (a model names its own number of "
            "experts and gating kind)",
        ),
        (
            "[variants.v]\nnoise_max = 3\n[models.a]\nn_experts = 4",
            "models",
            "set either models or variants, not both (a model names its own number of "
            "experts and gating kind)",
        ),
        ("n_experts = [2, 4, 2]", "n_experts", "Value error, values are repeated"),
    ],
)
def test_models(tmp_path, body, field, words):
    assert_refused(tmp_path, body, field, words)


# ------------------------------------------------------------------ parameters
@pytest.mark.parametrize(
    "body, field, words",
    [
        ("[overrides]\nnoise_max = []", "overrides", "Value error, noise_max: empty list"),
        (
            "[overrides]\nnoise_max = [5.0, 5]",
            "overrides",
            "Value error, noise_max: values are repeated",
        ),
        (
            "[models.a]\nn_experts = 4\ntrial_timeout = 20.0",
            "models.a.trial_timeout",
            "20.0 s exceeds the supported maximum of 10.0 s",
        ),
    ],
)
def test_parameters(tmp_path, body, field, words):
    assert_refused(tmp_path, body, field, words)


# ------------------------------------------------------------------ geometry
@pytest.mark.parametrize(
    "body, field, words",
    [
        (  # the field is the model's own setting, not overrides
            "[models.a]\nn_experts = 4\ncup_y = 0.38",
            "models.a.cup_y",
            "the handle of 'left' (180 deg) at (0.000, 0.380) m is out of the arm's reach",
        ),
        (
            "[conditions]\nback = {angle = 90}\n[overrides]\ncup_y = 0.33",
            "conditions.back.angle",
            "the handle of 'back' (90 deg) at (0.040, 0.370) m is out of the arm's reach",
        ),
    ],
)
def test_geometry(tmp_path, body, field, words):
    assert_refused(tmp_path, body, field, words)


# ------------------------------------------------------------------ init_from
@pytest.mark.parametrize("option", ["init_window = 2", "init_experiment = 'one'"])
def test_init_options_need_init_from(tmp_path, option):
    name = option.split()[0]
    assert_refused(tmp_path, option, "(top level)", f"Value error, {name}: set only with init_from")


def test_init_from_must_be_a_results_directory(tmp_path):
    """Read, the file is valid (its source may be trained later); run, it is refused in
    one line naming the file and the field, before anything is written."""
    for source, words in [
        (tmp_path / "does-not-exist", "no such results directory"),
        (tmp_path, "not an mjx-reach results directory (no manifest.json)"),
    ]:
        path = write(tmp_path, f'experiments = ["two"]\ninit_from = "{source}"')
        spec = load_spec(path)
        out = tmp_path / "out"
        with pytest.raises(SpecError) as err:
            SweepRun(spec, path.read_text(), out).run(progress=False)
        assert str(err.value) == f"{path}: field 'init_from': {source}: {words}"
        assert not out.exists()


# ------------------------------------------------------------------ the command line
@pytest.mark.parametrize(
    "body, message",
    [
        (
            "experiments = [['far', 'up']]\n[conditions]\nfar = {angle = 150}",
            "unknown condition(s) ['up']",
        ),
        ('experiments = ["two"]\ninit_from = "{tmp}/nowhere"', "no such results directory"),
    ],
)
def test_the_command_line_refuses_in_one_line_and_leaves_results_alone(tmp_path, body, message):
    out = tmp_path / "results"
    (out / "agents").mkdir(parents=True)
    (out / "manifest.json").write_text('{"format": "mjx-reach-results"}\n')
    (out / "agents" / "a.npz").write_bytes(bytes(range(256)))

    def files() -> dict[str, str]:
        return {
            str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*"))
            if p.is_file()
        }

    before = files()
    path = write(tmp_path, body.replace("{tmp}", str(tmp_path)))
    run = subprocess.run(
        [str(Path(sys.executable).with_name("mjx-reach")), "sweep", str(path), "--out", str(out)]
        + ["--resume", "--quiet"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert run.returncode != 0
    lines = (run.stdout + run.stderr).splitlines()
    assert len(lines) == 1, lines
    assert re.fullmatch(rf"mjx-reach: error: {re.escape(str(path))}: field '[^']+': .+", lines[0])
    assert message in lines[0]
    assert files() == before
