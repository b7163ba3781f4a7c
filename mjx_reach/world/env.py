"""The reaching world of Caligiore et al. (2010) in MuJoCo MJX (docs/model.md section 1).

A planar 2-DOF arm driven by PD "muscles" (MuJoCo ``position`` actuators) must touch the
handle of a cup fixed on the plane. The handle sits at one of three poses (the condition):
left, centre (facing the robot) or right of the cup. The condition is a traced integer, so
one batch may mix conditions.

The environment is pure, in the style of gymnax / mujoco_playground::

    world = World(WorldConfig())
    state = world.reset(params, key, condition)          # random start, never touching
    state, reward, terminated, truncated = world.step(params, state, equilibrium_point)

``terminated`` is a touch (of the handle, +1, or of the cup, -0.2), ``truncated`` the
trial time-out (docs/model.md: it ends the trial with r = 0). The state carries only what the
physics needs (joint angles and velocities, since position actuators have no activation
state); an ``mjx.Data`` is rebuilt around it from a template each step.

Touch detection. Within a control period the physics runs ``substeps`` MJX steps in a
``lax.scan``. ``mjx.step`` evaluates the kinematics of the posture it starts from, so the
touch test of every substep reads those kinematics, and one extra kinematics call checks
the posture the period ends in: every physics sample of the trial is tested exactly once
(the start posture of a period was the end posture of the previous one). If a substep
touches both the handle and the cup, the handle wins. The first touch of a period decides
its reward. ``contact_mode="geometric"`` (default) compares planar centre distances with the
geoms' radii; ``contact_mode="mjx"`` enables the two explicit contact pairs of the MJCF and
reads MJX's own collision distances (about 20x slower on CPU).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from collections.abc import Callable
from importlib import resources
from typing import Annotated, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_reach.core.names import CONDITIONS
from mjx_reach.core.parameters import Range
from mjx_reach.world._mjx import mjx
from mjx_reach.world.geometry import (
    CANONICAL_ANGLES,
    GeometryError,
    GeometryParams,
    Layout,
    gaze_window,
    handle_positions,
)
from mjx_reach.world.geometry import gaze_angles as geometry_gaze_angles
from mjx_reach.world.linalg import closed_form_cholesky

__all__ = ["CONDITIONS", "GeometryError", "GeometryParams", "Layout", "World", "WorldConfig"]

HANDLE_REWARD = 1.0
CUP_REWARD = -0.2
GRID_SIZE = 8
"""The test grid is GRID_SIZE x GRID_SIZE start postures (docs/model.md section 7)."""


def default_model_path() -> str:
    """Path of the MJCF shipped with the package (``python -m mujoco.viewer`` opens it)."""
    return str(resources.files("mjx_reach.world") / "assets" / "arm.xml")


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Static (shape- and program-setting) world configuration.

    Attributes:
      control_period: seconds between two actions of the agent (docs/model.md: 50 ms).
      substeps: MJX steps per control period (10 ms each by default); the MJCF timestep
        is overwritten with ``control_period / substeps``.
      contact_mode: ``"geometric"`` or ``"mjx"`` (see the module docstring).
      model_path: MJCF file; ``None`` for the packaged ``assets/arm.xml``.
      grid_clearance: minimum distance (m) between the hand and any touch zone for a test
        grid start; vertices closer than that are moved along the elbow axis (docs/world.md).
      closed_form_linalg: MJX's small Cholesky factorisations and solves written out in
        closed form (:mod:`mjx_reach.world.linalg`; the same physics to float32 rounding, about
        half the world's time on CPU); ``False`` keeps MJX's LAPACK calls (the bench times
        both).
      extra_conditions: handle conditions beyond left / centre / right, ``((name, angle
        in degrees around the cup), ...)``, appended to the three (issue 19).
    """

    control_period: float = 0.05
    substeps: int = 5
    contact_mode: str = "geometric"
    model_path: str | None = None
    grid_clearance: float = 0.005
    closed_form_linalg: bool = True
    extra_conditions: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("control_period", "substeps", "contact_mode"):
            check_world_setting(name, getattr(self, name))

    @property
    def conditions(self) -> dict[str, float]:
        """``{name: angle}`` of every condition, in the order of the condition index."""
        return {**CANONICAL_ANGLES, **dict(self.extra_conditions)}


CONTACT_MODES = ("geometric", "mjx")


def check_world_setting(name: str, value) -> None:
    """ValueError unless ``value`` is admissible for the ``WorldConfig`` field ``name``
    (the sweep file's ``[world]`` table is checked by the same function)."""
    if name == "contact_mode" and value not in CONTACT_MODES:
        raise ValueError(f"contact_mode must be one of {CONTACT_MODES}, got {value!r}")
    if name == "substeps" and not 1 <= value <= 1000:
        raise ValueError(f"substeps must be in [1, 1000], got {value}")
    if name == "control_period" and not 0 < value <= 1.0:
        raise ValueError(f"control_period must be in (0, 1] s, got {value}")


class WorldParams(NamedTuple):
    """Numeric world parameters (a pytree: a sweep may vmap over them)."""

    trial_timeout: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 4.0
    """Seconds of simulated time after which a trial is truncated (docs/model.md section 1)."""


class WorldState(NamedTuple):
    """State of one replicate's world. Shapes for one replicate; vmap adds leading axes.

    Attributes:
      qpos: [2] shoulder and elbow angles (rad).
      qvel: [2] joint velocities (rad/s).
      condition: [] int32 handle condition index (into ``WorldConfig.conditions``).
      trial_time: [] seconds since the trial started.
      hand_pos: [2] hand centre on the plane (m), from the MJX kinematics of ``qpos``.
      handle_pos: [2] handle centre on the plane (m).
      gaze: [2] pan and tilt (rad) of the eye fixating the handle (the gaze reflex).
      cup_pos: [2] cup centre on the plane (m).
    """

    qpos: jax.Array
    qvel: jax.Array
    condition: jax.Array
    trial_time: jax.Array
    hand_pos: jax.Array
    handle_pos: jax.Array
    gaze: jax.Array
    cup_pos: jax.Array


class _Jitted(NamedTuple):
    reset: Callable
    reset_to: Callable
    step: Callable


def _load_mjmodel(config: WorldConfig) -> mujoco.MjModel:
    path = config.model_path or default_model_path()
    model = mujoco.MjModel.from_xml_path(path)
    model.opt.timestep = config.control_period / config.substeps
    if config.contact_mode == "geometric":
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return model


def gaze_angles(eye_pos: np.ndarray | jax.Array, target_pos: np.ndarray | jax.Array):
    """:func:`mjx_reach.world.geometry.gaze_angles` in NumPy or, for JAX arrays, traced."""
    traced = isinstance(target_pos, jax.Array) or isinstance(eye_pos, jax.Array)
    return geometry_gaze_angles(eye_pos, target_pos, jnp if traced else np)


class World:
    """The MJX reaching world. Construction reads the MJCF once and looks up every id;
    ``reset``, ``reset_to`` and ``step`` are pure and jit/vmap-able."""

    def __init__(self, config: WorldConfig | None = None):
        self.config = config or WorldConfig()
        self.mj_model = _load_mjmodel(self.config)
        self.mjx_model = mjx.put_model(self.mj_model)
        m = self.mj_model

        def geom_id(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.hand_geom = geom_id("hand")
        self.handle_geom = geom_id("handle")
        self.cup_geom = geom_id("cup")
        self.hand_radius = float(m.geom_size[self.hand_geom, 0])
        self.handle_radius = float(m.geom_size[self.handle_geom, 0])
        self.cup_radius = float(m.geom_size[self.cup_geom, 0])
        handle_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "handle")
        self.handle_mocap = int(m.body_mocapid[handle_body])
        self.shoulder_pos = np.array(
            m.body_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "upper_arm")]
        )
        self.joint_low = np.array(m.jnt_range[:2, 0], dtype=np.float64)
        self.joint_high = np.array(m.jnt_range[:2, 1], dtype=np.float64)

        # Host-side forward pass for the MJCF's own geometry: cup, eye, handle height.
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)

        def site(name: str) -> np.ndarray:
            return d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)]

        self.mjcf_cup_pos = d.geom_xpos[self.cup_geom].copy()
        self.handle_height = float(m.body_pos[handle_body][2])
        self.eye_pos = site("eye").copy()
        self.condition_names = tuple(self.config.conditions)
        self.condition_angles = tuple(self.config.conditions.values())

        # MuJoCo orders contact pairs by itself: find which pair is which, once.
        pairs = [frozenset((int(m.pair_geom1[i]), int(m.pair_geom2[i]))) for i in range(m.npair)]
        try:
            self.handle_pair = pairs.index(frozenset((self.hand_geom, self.handle_geom)))
            self.cup_pair = pairs.index(frozenset((self.hand_geom, self.cup_geom)))
        except ValueError as err:
            raise ValueError(
                f"the MJCF needs contact pairs hand-handle and hand-cup: {err}"
            ) from None

        self._template = mjx.make_data(self.mjx_model)
        self._layouts: dict[tuple, Layout] = {}
        self._grid_moved: dict[tuple, np.ndarray] = {}
        self.default_layout = self.layout()
        # The default geometry, for the NumPy twin and peer (which model it alone).
        self.handle_poses = np.concatenate(
            [
                self._handles(GeometryParams(), self.condition_angles),
                np.full((len(self.condition_names), 1), self.handle_height),
            ],
            axis=1,
        )  # [C, 3]
        self.cup_pos = self.mjcf_cup_pos
        self.handle_gaze = np.stack([gaze_angles(self.eye_pos, p) for p in self.handle_poses])
        self._grid = np.asarray(self.default_layout.test_grid, np.float64)

    # ----------------------------------------------------------------- geometry
    @property
    def n_conditions(self) -> int:
        return len(self.condition_names)

    def _handles(self, geometry: GeometryParams, angles) -> np.ndarray:
        return handle_positions(geometry, angles)

    def layout(self, geometry: GeometryParams | None = None, angles=None) -> Layout:
        """The traced geometry of ``geometry`` (default: the MJCF's) with handles at
        ``angles`` (degrees; default: the conditions of the config), float32 arrays:
        handles, cup, the eye map's window (around the three canonical handles of this
        geometry, as ``PerceptionConfig.for_world``) and the test grid's starts, cleared
        of every touch zone of this geometry (docs/world.md). Cached per geometry."""
        geometry = GeometryParams(*(float(v) for v in (geometry or GeometryParams())))
        angles = tuple(float(a) for a in (self.condition_angles if angles is None else angles))
        key = (geometry, angles)
        if key not in self._layouts:
            if self.config.contact_mode == "mjx" and (geometry.cup_x, geometry.cup_y) != (
                GeometryParams().cup_x,
                GeometryParams().cup_y,
            ):
                raise GeometryError(
                    "cup_x, cup_y: contact_mode 'mjx' reads the MJCF's cup, so it keeps the "
                    "cup where the MJCF puts it"
                )
            handles = self._handles(geometry, angles)
            cup = np.array([geometry.cup_x, geometry.cup_y], np.float64)
            canonical = self._handles(geometry, CANONICAL_ANGLES.values())
            gaze = np.stack(
                [
                    gaze_angles(self.eye_pos, np.array([x, y, self.handle_height]))
                    for x, y in canonical
                ]
            )
            low, high = gaze_window(gaze)
            grid, self._grid_moved[key] = self._build_test_grid(handles, cup)
            self._layouts[key] = Layout(
                handle_pos=np.asarray(handles, np.float32),
                cup_pos=np.asarray(cup, np.float32),
                gaze_low=np.asarray(low, np.float32),
                gaze_scale=np.asarray(20.0 / (high - low), np.float32),
                test_grid=np.asarray(grid, np.float32),
            )
        return self._layouts[key]

    def _layout_or_default(self, layout: Layout | None) -> Layout:
        return self.default_layout if layout is None else layout

    # ----------------------------------------------------------------- kinematics
    def _data(self, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array, handle_pos: jax.Array):
        mocap = jnp.concatenate([handle_pos, jnp.full(1, self.handle_height, jnp.float32)])
        mocap_pos = self._template.mocap_pos.at[self.handle_mocap].set(mocap)
        return self._template.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, mocap_pos=mocap_pos)

    def _touch_distances(self, data: mjx.Data, cup_pos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Signed gaps (m, negative = touching) hand-handle and hand-cup of ``data``'s
        kinematics, the cup at ``cup_pos`` [2]."""
        if self.config.contact_mode == "mjx":
            dist = data._impl.contact.dist
            return dist[self.handle_pair], dist[self.cup_pair]
        hand = data.geom_xpos[self.hand_geom, :2]
        handle = data.geom_xpos[self.handle_geom, :2]
        return self.planar_gaps(hand, handle, cup_pos)

    def planar_gaps(self, hand, handle, cup=None):
        """Hand-handle and hand-cup gaps (m, negative = touching) of hand, handle and cup
        centres [..., 2] on the plane (the cup by default where the MJCF puts it): centre
        distance less the two radii. NumPy in, NumPy out; JAX in, JAX out."""
        xp = np if isinstance(hand, np.ndarray) and isinstance(handle, np.ndarray) else jnp
        cup = xp.asarray(self.mjcf_cup_pos[:2], hand.dtype) if cup is None else cup
        gap_handle = xp.linalg.norm(hand - handle, axis=-1) - self.hand_radius - self.handle_radius
        gap_cup = xp.linalg.norm(hand - cup, axis=-1) - self.hand_radius - self.cup_radius
        return gap_handle, gap_cup

    def _kinematics(self, data: mjx.Data) -> mjx.Data:
        data = mjx.kinematics(self.mjx_model, data)
        if self.config.contact_mode == "mjx":
            data = mjx.collision(self.mjx_model, data)
        return data

    def touch_gaps(
        self, qpos: jax.Array, condition: jax.Array, layout: Layout | None = None
    ) -> tuple[jax.Array, jax.Array]:
        """Hand-handle and hand-cup gaps (m) of posture ``qpos`` [2] in ``condition``."""
        layout = self._layout_or_default(layout)
        zeros = jnp.zeros(2, jnp.float32)
        handle = jnp.asarray(layout.handle_pos, jnp.float32)[condition]
        data = self._kinematics(self._data(qpos, zeros, qpos, handle))
        return self._touch_distances(data, jnp.asarray(layout.cup_pos, jnp.float32))

    def hand_position(self, qpos: jax.Array) -> jax.Array:
        """Hand centre [2] on the plane for posture ``qpos`` [2] (MJX kinematics)."""
        zeros = jnp.zeros(2, jnp.float32)
        handle = jnp.asarray(self.default_layout.handle_pos[0], jnp.float32)
        data = mjx.kinematics(self.mjx_model, self._data(qpos, zeros, qpos, handle))
        return data.geom_xpos[self.hand_geom, :2]

    # ----------------------------------------------------------------- reset / step
    def reset_to(
        self,
        params: WorldParams,
        qpos: jax.Array,
        condition: jax.Array,
        layout: Layout | None = None,
    ) -> WorldState:
        """A trial starting at rest in posture ``qpos`` [2] with the handle of
        ``condition`` in ``layout`` (default: the MJCF's geometry). No touch check: tests
        use this to place the hand on the handle."""
        del params
        layout = self._layout_or_default(layout)
        qpos = jnp.asarray(qpos, jnp.float32)
        condition = jnp.asarray(condition, jnp.int32)
        handle = jnp.asarray(layout.handle_pos, jnp.float32)[condition]
        handle_3d = jnp.concatenate([handle, jnp.full(1, self.handle_height, jnp.float32)])
        return WorldState(
            qpos=qpos,
            qvel=jnp.zeros(2, jnp.float32),
            condition=condition,
            trial_time=jnp.zeros((), jnp.float32),
            hand_pos=self.planar_hand_position(qpos),
            handle_pos=handle,
            gaze=gaze_angles(jnp.asarray(self.eye_pos, jnp.float32), handle_3d),
            cup_pos=jnp.asarray(layout.cup_pos, jnp.float32),
        )

    def planar_hand_position(self, qpos: jax.Array) -> jax.Array:
        """Hand centre [2] of posture ``qpos`` [2] by the planar two-link formula, with the
        link lengths read from the MJCF. Equal to the MJX kinematics (tested to 1e-6 m) at a
        small fraction of the cost; used where a reset needs many candidate postures."""
        upper, fore = self.link_lengths
        shoulder, total = qpos[..., 0], qpos[..., 0] + qpos[..., 1]
        x = upper * jnp.cos(shoulder) + fore * jnp.cos(total)
        y = upper * jnp.sin(shoulder) + fore * jnp.sin(total)
        return jnp.stack([x, y], -1) + jnp.asarray(self.shoulder_pos[:2], jnp.float32)

    def planar_touch_gaps(
        self, qpos: jax.Array, condition: jax.Array, layout: Layout | None = None
    ):
        """Hand-handle and hand-cup gaps (m) of posture(s) ``qpos`` [..., 2], planar FK."""
        layout = self._layout_or_default(layout)
        handle = jnp.asarray(layout.handle_pos, jnp.float32)[condition]
        cup = jnp.asarray(layout.cup_pos, jnp.float32)
        return self.planar_gaps(self.planar_hand_position(qpos), handle, cup)

    def random_posture(
        self, key: jax.Array, condition: jax.Array, layout: Layout | None = None
    ) -> jax.Array:
        """A posture [2] uniform over the joint ranges, conditioned on not touching the cup
        or the handle of ``condition``: rejection sampling, 8 candidates at once (all 8 touch
        with probability about 1e-11), then a ``while_loop`` for the exact guarantee."""
        low = jnp.asarray(self.joint_low, jnp.float32)
        high = jnp.asarray(self.joint_high, jnp.float32)

        def draw(k, n):
            return jax.random.uniform(k, (n, 2), jnp.float32, low, high)

        def free(q):
            gap_handle, gap_cup = self.planar_touch_gaps(q, condition, layout)
            return (gap_handle >= 0) & (gap_cup >= 0)

        key, sub = jax.random.split(key)
        candidates = draw(sub, 8)
        ok = free(candidates)
        first = candidates[jnp.argmax(ok)]

        def body(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, draw(sub, 1)[0]

        _, qpos = jax.lax.while_loop(lambda c: ~free(c[1]), body, (key, first))
        return qpos

    def reset(
        self,
        params: WorldParams,
        key: jax.Array,
        condition: jax.Array,
        layout: Layout | None = None,
    ) -> WorldState:
        """A trial from a random start posture at rest (docs/model.md section 1)."""
        posture = self.random_posture(key, condition, layout)
        return self.reset_to(params, posture, condition, layout)

    def step(
        self, params: WorldParams, state: WorldState, equilibrium_point: jax.Array
    ) -> tuple[WorldState, jax.Array, jax.Array, jax.Array]:
        """Advance one control period with the muscles' equilibrium point [2] (rad).

        Returns ``(state, reward, terminated, truncated)``; reward is +1 (handle), -0.2
        (cup) or 0. The equilibrium point is clipped to the joint ranges (the actuators'
        ctrlrange); a non-finite one keeps the current posture."""
        equilibrium_point = jnp.asarray(equilibrium_point, jnp.float32)
        # A non-finite EP (a diverged agent) holds the posture: NaNs would otherwise drive
        # the constraint solver to its iteration limit on every substep.
        equilibrium_point = jnp.where(
            jnp.isfinite(equilibrium_point), equilibrium_point, state.qpos
        )
        ctrl = jnp.clip(
            equilibrium_point,
            jnp.asarray(self.joint_low, jnp.float32),
            jnp.asarray(self.joint_high, jnp.float32),
        )
        data = self._data(state.qpos, state.qvel, ctrl, state.handle_pos)

        def substep(carry, _):
            data, reward, touched = carry
            data = self._physics_step(data)
            reward, touched = self._latch_touch(data, state.cup_pos, reward, touched)
            return (data, reward, touched), None

        init = (data, jnp.zeros((), jnp.float32), jnp.zeros((), bool))
        (data, reward, touched), _ = jax.lax.scan(substep, init, None, length=self.config.substeps)
        final = self._kinematics(data)
        reward, touched = self._latch_touch(final, state.cup_pos, reward, touched)

        trial_time = state.trial_time + self.config.control_period
        # Compare in control steps to avoid float drift of the accumulated time.
        timeout_steps = jnp.round(params.trial_timeout / self.config.control_period)
        elapsed_steps = jnp.round(trial_time / self.config.control_period)
        truncated = (elapsed_steps >= timeout_steps) & ~touched
        new_state = state._replace(
            qpos=data.qpos,
            qvel=data.qvel,
            trial_time=trial_time,
            hand_pos=final.geom_xpos[self.hand_geom, :2],
        )
        return new_state, reward, touched, truncated

    def _physics_step(self, data: mjx.Data) -> mjx.Data:
        """One MJX step (``timestep`` of simulated time)."""
        linalg = closed_form_cholesky if self.config.closed_form_linalg else contextlib.nullcontext
        with linalg():
            return mjx.step(self.mjx_model, data)

    def _latch_touch(self, data: mjx.Data, cup_pos: jax.Array, reward, touched):
        gap_handle, gap_cup = self._touch_distances(data, cup_pos)
        on_handle = gap_handle < 0
        on_cup = gap_cup < 0
        now = jnp.where(on_handle, HANDLE_REWARD, jnp.where(on_cup, CUP_REWARD, 0.0))
        reward = jnp.where(touched, reward, now.astype(jnp.float32))
        return reward, touched | on_handle | on_cup

    # ----------------------------------------------------------------- the test grid
    def _build_test_grid(self, handles: np.ndarray, cup: np.ndarray):
        """([C, 64, 2] start postures, [C, 64] which were moved) of the noise-free tests
        (docs/model.md section 7) for handles at ``handles`` [C, 2], the cup at ``cup`` [2].

        The 8 x 8 vertices of a regular grid over the joint ranges. With any cup big enough
        to carry a handle, a few vertices fall inside its touch zone (the early probe had 3
        of 64); those, per condition, are moved along the elbow axis to the nearest posture
        at least ``grid_clearance`` from every touch zone, so every test trial starts
        untouched. docs/world.md lists how many vertices moved and by how much."""
        m = self.mj_model
        d = mujoco.MjData(m)
        s = np.linspace(self.joint_low[0], self.joint_high[0], GRID_SIZE)
        e = np.linspace(self.joint_low[1], self.joint_high[1], GRID_SIZE)
        base = np.stack(np.meshgrid(s, e, indexing="ij"), -1).reshape(-1, 2)
        grids = np.zeros((len(handles), base.shape[0], 2))
        moved = np.zeros((len(handles), base.shape[0]), bool)
        for c, handle in enumerate(handles):

            def clearance(q, handle=handle):
                d.qpos[:] = q
                mujoco.mj_kinematics(m, d)
                return min(self.planar_gaps(d.geom_xpos[self.hand_geom, :2], handle[:2], cup))

            for i, q in enumerate(base):
                if clearance(q) >= self.config.grid_clearance:
                    grids[c, i] = q
                    continue
                offsets = np.linspace(0.0, self.joint_high[1] - self.joint_low[1], 2401)[1:]
                for off in offsets:
                    found = None
                    for sign in (1.0, -1.0):
                        cand = q + np.array([0.0, sign * off])
                        inside = self.joint_low[1] <= cand[1] <= self.joint_high[1]
                        if inside and clearance(cand) >= self.config.grid_clearance:
                            found = cand
                            break
                    if found is not None:
                        break
                if found is None:
                    raise GeometryError(
                        f"no test start clear of the touch zones near posture {q} (handle at "
                        f"{handle}, cup at {cup})"
                    )
                grids[c, i] = found
                moved[c, i] = True
        return grids, moved

    @property
    def grid_moved(self) -> np.ndarray:
        """[C, 64] which test starts of the default layout were moved clear of a touch
        zone (docs/world.md)."""
        return self._grid_moved[(GeometryParams(), tuple(float(a) for a in self.condition_angles))]

    def test_grid(self, condition: int | None = None) -> np.ndarray:
        """Test start postures of the default layout: [64, 2] for one condition, [C, 64, 2]
        for all."""
        return self._grid if condition is None else self._grid[condition]

    @functools.cached_property
    def jitted(self) -> _Jitted:
        """``jax.jit`` of ``reset``, ``reset_to`` and ``step``, compiled once per world."""
        return _Jitted(jax.jit(self.reset), jax.jit(self.reset_to), jax.jit(self.step))

    @functools.cached_property
    def link_lengths(self) -> tuple[float, float]:
        """Shoulder-elbow and elbow-hand-centre distances (m), read from the MJCF."""
        m = self.mj_model
        forearm = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "forearm")
        return (
            float(np.linalg.norm(m.body_pos[forearm][:2])),
            float(np.linalg.norm(m.geom_pos[self.hand_geom][:2])),
        )

    def posture_for_hand(self, hand_xy) -> np.ndarray:
        """Inverse kinematics: the posture [2] (elbow flexed, q2 > 0) that puts the hand
        centre at ``hand_xy`` [2]; raises ValueError when out of reach or range."""
        upper, fore = self.link_lengths
        x, y = float(hand_xy[0]), float(hand_xy[1])
        cos_elbow = (x * x + y * y - upper**2 - fore**2) / (2 * upper * fore)
        if abs(cos_elbow) > 1:
            raise ValueError(f"hand position {hand_xy} is out of reach")
        elbow = np.arccos(cos_elbow)
        shoulder = np.arctan2(y, x) - np.arctan2(fore * np.sin(elbow), upper + fore * np.cos(elbow))
        q = np.array([shoulder, elbow])
        if np.any(q < self.joint_low) or np.any(q > self.joint_high):
            raise ValueError(f"hand position {hand_xy} needs posture {q}, outside the joint ranges")
        return q

    @functools.cached_property
    def untrained_hand_position(self) -> np.ndarray:
        """Hand centre [2] at the equilibrium point an untrained actor sends from every
        posture: expert weights start at 0, so every output is sigmoid(0) = 0.5, the middle
        of both joint ranges. In the packaged world it lies 1 mm from the far side of the
        cup; with A rising (eq. 14) the arm is pulled there ever more strongly, which is
        why the centre handle is hard to discover (docs/world.md)."""
        middle = jnp.asarray((self.joint_low + self.joint_high) / 2, jnp.float32)
        return np.asarray(self.planar_hand_position(middle), np.float64)

    @functools.cached_property
    def max_hand_target_distance(self) -> float:
        """Largest hand-to-handle distance over the workspace and the three conditions (m):
        the default scale D of the displacement code (docs/model.md section 2)."""
        m = self.mj_model
        d = mujoco.MjData(m)
        best = 0.0
        for q1 in np.linspace(self.joint_low[0], self.joint_high[0], 41):
            for q2 in np.linspace(self.joint_low[1], self.joint_high[1], 41):
                d.qpos[:] = (q1, q2)
                mujoco.mj_kinematics(m, d)
                hand = d.geom_xpos[self.hand_geom, :2]
                for handle in self.handle_poses:
                    best = max(best, float(np.linalg.norm(hand - handle[:2])))
        return best
