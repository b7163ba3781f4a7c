"""Users' gates from files of their own (docs/model.md section 3a, "Plugins").

A plugin is a Python file that registers one or more gates with
:func:`mjx_reach.agent.gating.register_gate`. :func:`load_plugin` runs it and checks each gate
it registered, before anything is trained: called traced on test potentials (random ones for
E = 1 ... 8, ties, large and negative values), a gate must return E non-negative numbers,
summing to 1, without NaN. A failure is a :class:`PluginError` in one line naming the file
and the check.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reach.agent import gating

SUM_TOLERANCE = 1e-5
"""How far from 1 a plugin's gates may sum (float32 rounding of a softmax is ~1e-7)."""
NEGATIVE_TOLERANCE = 1e-7


class PluginError(ValueError):
    """A plugin file that cannot be used (one line naming the file and what failed)."""


_LOADED: dict[Path, tuple[str, ...]] = {}


def probe_potentials() -> list[np.ndarray]:
    """The potentials a plugin's gate is checked on: for E = 1 ... 8, random normal ones,
    all tied, large positive and large negative ones."""
    rng = np.random.default_rng(0)
    cases = []
    for e in range(1, 9):
        cases += [
            rng.normal(size=e).astype(np.float32),
            np.zeros(e, np.float32),
            (1e3 * rng.normal(size=e)).astype(np.float32),
            (-50.0 - rng.uniform(size=e)).astype(np.float32),
        ]
    return cases


def check_gate(name: str, fn: gating.GateFunction, source: str) -> None:
    """Refuse (``PluginError``) a gate that is not a distribution on :func:`probe_potentials`."""
    for potential in probe_potentials():
        e = potential.shape[0]
        try:
            out = jax.jit(lambda p: fn(p, gating.ranks(p)))(jnp.asarray(potential))
            out = np.asarray(out)
        except Exception as err:  # a user's code: any failure is reported in one line
            reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise PluginError(
                f"{source}: gate {name!r} fails under jax.jit on {e} experts ({reason})"
            ) from None
        where = f"{source}: gate {name!r} on {e} experts (potentials {np.round(potential, 3)})"
        if out.shape != (e,):
            raise PluginError(f"{where}: wrong shape {out.shape}, expected ({e},)")
        if np.isnan(out).any():
            raise PluginError(f"{where}: NaN gates")
        if (out < -NEGATIVE_TOLERANCE).any():
            raise PluginError(f"{where}: negative gate {out.min():.3g}")
        if abs(float(out.sum()) - 1.0) > SUM_TOLERANCE:
            raise PluginError(f"{where}: gates sum to {out.sum():.6g}, not 1")


def load_plugin(path: str | Path) -> tuple[str, ...]:
    """Run the plugin file at ``path`` (once per process), check the gates it registers and
    return their names. ``PluginError`` if the file does not exist, fails to run, registers
    no gate, or registers one that is not a distribution."""
    path = Path(path).resolve()
    if path in _LOADED:
        return _LOADED[path]
    if not path.is_file():
        raise PluginError(f"{path}: no such plugin file")
    before = set(gating.plugin_gates())
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    spec = importlib.util.spec_from_file_location(f"mjx_reach_plugin_{digest}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as err:  # a user's code: any failure is reported in one line
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise PluginError(
            f"{path}: the plugin fails to run ({type(err).__name__}: {reason})"
        ) from None
    registered = tuple(n for n in gating.plugin_gates() if n not in before)
    if not registered:
        raise PluginError(
            f"{path}: the plugin registers no gate (decorate a function with "
            "@mjx_reach.agent.gating.register_gate(NAME))"
        )
    try:
        for name in registered:
            check_gate(name, gating.plugin_gates()[name], str(path))
    except PluginError:
        for name in registered:  # a refused plugin leaves no gate behind
            gating.unregister_gate(name)
        raise
    _LOADED[path] = registered
    return registered
