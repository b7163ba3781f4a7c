"""The world's fixed geometry in plain NumPy, the one reader both baselines share: the
float64 twin (:mod:`mjx_reach.baselines.twin`, the test oracle) and the batched peer
(:mod:`mjx_reach.baselines.peer`, the speed baseline). It reads a ``World`` or, with the
same formulas, the MJCF alone (MuJoCo, no JAX backend): the default geometry of
docs/model.md section 1a, which is all the baselines model.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Any

import mujoco
import numpy as np

from mjx_reach.core.names import CONDITIONS
from mjx_reach.world.env import WorldConfig, default_model_path, gaze_angles
from mjx_reach.world.perception import PerceptionConfig


@dataclasses.dataclass(frozen=True)
class BaselineGeometry:
    """The world's fixed geometry in plain NumPy (picklable, JAX-free).

    Attributes:
      model_path: the MJCF; control_period (s) and substeps as in ``WorldConfig``.
      joint_low, joint_high: [2] joint ranges (rad).
      link_lengths: shoulder-elbow and elbow-hand-centre distances (m).
      shoulder_xy: [2] shoulder position on the plane.
      handle_xy: [3, 2] handle centres of the conditions (left, centre, right).
      cup_xy: [2] cup centre.
      handle_reach, cup_reach: hand radius + handle radius, hand radius + cup radius (m):
        a touch is a centre distance below these.
      handle_gaze: [3, 2] pan and tilt of the eye fixating each handle.
      joint_range, gaze_range: the map ranges of ``PerceptionConfig.for_world``.
    """

    model_path: str
    control_period: float
    substeps: int
    joint_low: np.ndarray
    joint_high: np.ndarray
    link_lengths: tuple[float, float]
    shoulder_xy: np.ndarray
    handle_xy: np.ndarray
    cup_xy: np.ndarray
    handle_reach: float
    cup_reach: float
    handle_gaze: np.ndarray
    joint_range: tuple[tuple[float, float], tuple[float, float]]
    gaze_range: tuple[tuple[float, float], tuple[float, float]]

    @classmethod
    def from_world(cls, world: Any) -> BaselineGeometry:
        """The geometry of a :class:`mjx_reach.world.env.World` (values copied)."""
        perception = PerceptionConfig.for_world(world)
        return cls(
            model_path=world.config.model_path or default_model_path(),
            control_period=float(world.config.control_period),
            substeps=int(world.config.substeps),
            joint_low=np.array(world.joint_low, np.float64),
            joint_high=np.array(world.joint_high, np.float64),
            link_lengths=tuple(float(v) for v in world.link_lengths),
            shoulder_xy=np.array(world.shoulder_pos[:2], np.float64),
            handle_xy=np.array(world.handle_poses[:, :2], np.float64),
            cup_xy=np.array(world.cup_pos[:2], np.float64),
            handle_reach=float(world.hand_radius + world.handle_radius),
            cup_reach=float(world.hand_radius + world.cup_radius),
            handle_gaze=np.array(world.handle_gaze, np.float64),
            joint_range=perception.joint_range,
            gaze_range=perception.gaze_range,
        )

    @classmethod
    def native(cls, config: WorldConfig | None = None) -> BaselineGeometry:
        """The same geometry read from the MJCF with MuJoCo alone (no JAX backend), by the
        formulas of ``World.__init__`` and ``World.link_lengths`` (tested equal)."""
        config = config or WorldConfig()
        path = config.model_path or default_model_path()
        m = mujoco.MjModel.from_xml_path(path)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)

        def ident(kind: mujoco.mjtObj, name: str) -> int:
            return mujoco.mj_name2id(m, kind, name)

        geom, body, site = (
            mujoco.mjtObj.mjOBJ_GEOM,
            mujoco.mjtObj.mjOBJ_BODY,
            mujoco.mjtObj.mjOBJ_SITE,
        )
        hand, handle, cup = ident(geom, "hand"), ident(geom, "handle"), ident(geom, "cup")
        radius = m.geom_size[:, 0]
        handles = np.stack([d.site_xpos[ident(site, f"handle_{c}")].copy() for c in CONDITIONS])
        eye = d.site_xpos[ident(site, "eye")].copy()
        forearm = ident(body, "forearm")
        lengths = (
            float(np.linalg.norm(m.body_pos[forearm][:2])),
            float(np.linalg.norm(m.geom_pos[hand][:2])),
        )

        low = np.array(m.jnt_range[:2, 0], np.float64)
        high = np.array(m.jnt_range[:2, 1], np.float64)
        gaze = np.stack([gaze_angles(eye, p) for p in handles])
        # PerceptionConfig.for_world reads only these three
        ranges = SimpleNamespace(handle_gaze=gaze, joint_low=low, joint_high=high)
        perception = PerceptionConfig.for_world(ranges)
        return cls(
            model_path=path,
            control_period=float(config.control_period),
            substeps=int(config.substeps),
            joint_low=low,
            joint_high=high,
            link_lengths=lengths,
            shoulder_xy=np.array(m.body_pos[ident(body, "upper_arm")][:2], np.float64),
            handle_xy=handles[:, :2].copy(),
            cup_xy=d.geom_xpos[cup][:2].copy(),
            handle_reach=float(radius[hand] + radius[handle]),
            cup_reach=float(radius[hand] + radius[cup]),
            handle_gaze=gaze,
            joint_range=perception.joint_range,
            gaze_range=perception.gaze_range,
        )

    def hand_xy(self, qpos: np.ndarray) -> np.ndarray:
        """Hand centres [..., 2] of postures ``qpos`` [..., 2] (planar two-link formula)."""
        upper, fore = self.link_lengths
        shoulder = qpos[..., 0]
        total = shoulder + qpos[..., 1]
        out = np.empty(qpos.shape, np.result_type(qpos.dtype, np.float32))
        out[..., 0] = upper * np.cos(shoulder) + fore * np.cos(total) + self.shoulder_xy[0]
        out[..., 1] = upper * np.sin(shoulder) + fore * np.sin(total) + self.shoulder_xy[1]
        return out

    def touches(self, hand: np.ndarray, condition: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(on_handle, on_cup) bool [B, ...] of hand centres ``hand`` [B, ..., 2] in
        conditions [B], as ``twin.NativeWorld.touch`` (centre distance < reach)."""
        handle = self.handle_xy[condition].reshape(
            (len(condition),) + (1,) * (hand.ndim - 2) + (2,)
        )
        d_handle = hand - handle
        d_cup = hand - self.cup_xy
        on_handle = np.sqrt(np.sum(d_handle * d_handle, -1)) < self.handle_reach
        on_cup = np.sqrt(np.sum(d_cup * d_cup, -1)) < self.cup_reach
        return on_handle, on_cup


def as_geometry(geometry: Any) -> BaselineGeometry:
    """A :class:`BaselineGeometry` of ``None`` (the MJCF's), a ``World`` or itself."""
    if geometry is None:
        return BaselineGeometry.native()
    if isinstance(geometry, BaselineGeometry):
        return geometry
    return BaselineGeometry.from_world(geometry)
