"""The import layers of docs/architecture.md, held by import-linter's contracts in
pyproject.toml: the package keeps them, and an import that runs upward is caught."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(package_parent: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT), "--config", str(REPO / "pyproject.toml"), "--no-cache"],
        cwd=package_parent,
        env={"PYTHONPATH": str(package_parent), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )


@pytest.fixture(scope="module")
def copy_of_package(tmp_path_factory):
    def make() -> Path:
        parent = tmp_path_factory.mktemp("pkg")
        shutil.copytree(
            REPO / "mjx_reach", parent / "mjx_reach", ignore=shutil.ignore_patterns("__pycache__")
        )
        return parent

    return make


def test_the_package_keeps_its_layers():
    out = _lint(REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "2 kept, 0 broken" in out.stdout


@pytest.mark.parametrize(
    ("module", "upward_import", "broken"),
    [
        # the world reaching up into the analysis (rooms contract)
        ("world/geometry.py", "from mjx_reach.analysis import stats", "rooms"),
        # the runner's old shape: saving agents through the room above the sweep
        ("sweep/runner.py", "from mjx_reach.trained import agents", "rooms"),
        # a lazy import inside a function counts too
        ("core/atomic.py", "def _f():\n    from mjx_reach.training import train\n", "rooms"),
        # inside the sweep: the store reading the runner
        ("sweep/store.py", "from mjx_reach.sweep import runner", "sweep's modules"),
    ],
)
def test_an_upward_import_is_caught(copy_of_package, module, upward_import, broken):
    parent = copy_of_package()
    path = parent / "mjx_reach" / module
    path.write_text(path.read_text() + "\n" + upward_import + "\n")
    out = _lint(parent)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "1 kept, 1 broken" in out.stdout
    assert f"{broken}, top to bottom BROKEN" in out.stdout


def test_the_rooms_import_neither_jax_nor_mujoco():
    """The rooms' packages are light: reading results, names or geometry needs no JAX."""
    script = (
        "import sys\n"
        "import mjx_reach, mjx_reach.core, mjx_reach.world, mjx_reach.training\n"
        "import mjx_reach.trained, mjx_reach.tools, mjx_reach.sweep\n"
        "import mjx_reach.core.names, mjx_reach.core.atomic, mjx_reach.core.provenance\n"
        "print([m for m in ('jax', 'mujoco') if m in sys.modules])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=REPO
    )
    assert out.stdout.strip() == "[]"
