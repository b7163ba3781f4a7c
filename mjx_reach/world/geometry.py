"""Where the cup and its handle are: the world's geometry as parameters (issue 19;
docs/world.md, docs/model.md section 1).

The cup stands at ``(cup_x, cup_y)`` on the plane; a condition puts the handle
``handle_distance`` from the cup's centre at an angle around it, in degrees counter-
clockwise from +x (the robot faces +y): ``right`` = 0, ``left`` = 180 and ``centre`` = 270
(facing the robot) are the paper's three. A sweep file may name more conditions by angle
(``[conditions] far_left = { angle = 150 }``); they are appended to the three.

The geometry's numbers are sweepable parameters (:class:`GeometryParams`, declared like
every other parameter), resolved on the host into a traced :class:`Layout` per replicate:
the handle and cup positions, the eye map's window and the test grid's start postures,
which the grid's clearance rule (docs/world.md) computes by a search on the host. So a
sweep over geometries compiles once; the defaults give, bit for bit, the world of the
packaged MJCF (its ``handle_*`` sites; tested).
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from typing import Annotated, NamedTuple

import numpy as np

from mjx_reach.core.names import CONDITIONS
from mjx_reach.core.parameters import Range

CANONICAL_ANGLES: dict[str, float] = {"left": 180.0, "centre": 270.0, "right": 0.0}
"""The paper's three handle conditions, by angle around the cup (degrees)."""
assert tuple(CANONICAL_ANGLES) == CONDITIONS


class GeometryParams(NamedTuple):
    """The geometry's numbers (sweep ``overrides``; resolved on the host into a
    :class:`Layout`). Defaults: the packaged MJCF's cup and handle sites."""

    cup_x: Annotated[float, Range(-0.4, 0.4)] = 0.04
    """Cup centre, x (m; the shoulder is at the origin, the robot faces +y)."""
    cup_y: Annotated[float, Range(-0.4, 0.4)] = 0.25
    """Cup centre, y (m)."""
    handle_distance: Annotated[float, Range(0.0, 0.2, low_open=True)] = 0.04
    """Distance of the handle's centre from the cup's centre (m)."""


class Layout(NamedTuple):
    """One replicate's geometry as the traced program sees it. C = conditions.

    Attributes:
      handle_pos: [C, 2] handle centre of each condition (m).
      cup_pos: [2] cup centre (m).
      gaze_low: [2] lower ends of the eye map's pan and tilt ranges (rad).
      gaze_scale: [2] grid spacings per radian of the eye map (20 / span).
      test_grid: [C, 64, 2] start postures of the noise-free tests (rad).
    """

    handle_pos: np.ndarray
    cup_pos: np.ndarray
    gaze_low: np.ndarray
    gaze_scale: np.ndarray
    test_grid: np.ndarray


def cos_sin_degrees(angle: float) -> tuple[float, float]:
    """cos and sin of an angle in degrees, exact at multiples of 90 (so that the default
    handles sit exactly where the MJCF's sites put them)."""
    quarter = angle / 90.0
    if quarter == round(quarter):
        return [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][int(round(quarter)) % 4]
    radians = math.radians(angle)
    return math.cos(radians), math.sin(radians)


def handle_positions(geometry: GeometryParams, angles) -> np.ndarray:
    """[C, 2] handle centres (float64) for the conditions' ``angles`` (degrees)."""
    cup = np.array([geometry.cup_x, geometry.cup_y], np.float64)
    out = []
    for angle in angles:
        c, s = cos_sin_degrees(float(angle))
        out.append([cup[0] + geometry.handle_distance * c, cup[1] + geometry.handle_distance * s])
    return np.asarray(out, np.float64).reshape(-1, 2)


def angle_grid(every_degrees: float) -> tuple[float, ...]:
    """Angles 0, every, 2 every, ... below 360 (the generalisation test's handles)."""
    n = int(round(360.0 / every_degrees))
    return tuple(float(i * every_degrees) for i in range(n) if i * every_degrees < 360.0 - 1e-9)


def angle_name(angle: float) -> str:
    """The name of a generalisation handle: ``"a150"``, ``"a22.5"``."""
    return f"a{angle:g}"


def gaze_angles(eye_pos, target_pos, xp=np):
    """Pan (azimuth from the +y axis, positive to the right) and tilt (elevation, negative
    looking down) of an eye at ``eye_pos`` [3] fixating ``target_pos`` [3]. Returns [2].
    ``xp`` is the array module (NumPy on the host, ``jax.numpy`` traced)."""
    delta = target_pos - eye_pos
    pan = xp.arctan2(delta[0], delta[1])
    tilt = xp.arctan2(delta[2], xp.sqrt(delta[0] ** 2 + delta[1] ** 2))
    return xp.stack([pan, tilt])


def gaze_window(gaze: np.ndarray, margin: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """(low [2], high [2]) of the eye map: a square window around the gaze directions
    ``gaze`` [3, 2] of the three canonical handles, padded by ``margin`` of its span on
    each side, so that the handles are well inside the map and several grid units apart."""
    gaze = np.asarray(gaze, np.float64)
    centre = (gaze.max(0) + gaze.min(0)) / 2
    half = (gaze.max(0) - gaze.min(0)).max() / 2 * (1 + 2 * margin)
    return centre - half, centre + half


GAZE_MAP_SPACINGS = 20
"""Grid spacings across the eye map (21 units a side; docs/model.md section 2)."""
GAZE_INSIDE_SPACINGS = 2.0
"""How far inside the eye map's window a trained handle's gaze must sit (grid spacings):
the tuning curves are ``exp(-d^2 / 2)`` in spacings, so at 2 spacings from the edge the
population's bump is cut only below exp(-2) = 0.14 of its peak, as it is for the
canonical handles (3.3 spacings in along the window's long axis)."""


class NamedWorld(NamedTuple):
    """A world a sweep file names (``world = "paper_like"``): geometry parameters and
    handle conditions of its own, by angle, which the sweep gets as if it had set them."""

    geometry: dict[str, float]
    conditions: dict[str, float]
    about: str


NAMED_WORLDS: dict[str, NamedWorld] = {
    "paper_like": NamedWorld(
        geometry={"handle_distance": 0.06},
        conditions={"h_a": 90.0, "h_b": 270.0, "h_c": 180.0},
        about=(
            "issue 29's world search, confirmed on 32 fresh seeds: the two handles 6 cm "
            "behind (h_a, 90 deg) and in front of (h_b, 270 deg) the cup, the third (h_c) "
            "on its left (180 deg); the cup where the packaged MJCF puts it. The world "
            "search's d6_s180_r180, bitwise (docs/results/README.md section 13)."
        ),
    ),
}
"""Worlds other than the default that a sweep file can name. Not the default: the
paper's Fig. 1 puts its two handles left and right of the cup."""


class GeometryError(ValueError):
    """A geometry the arm cannot work in; ``field`` names the offending setting."""

    def __init__(self, message: str, field: str = "overrides"):
        super().__init__(message)
        self.field = field


@dataclasses.dataclass(frozen=True)
class Arm:
    """What the geometry checks need of the MJCF, read with MuJoCo alone (no JAX)."""

    link_lengths: tuple[float, float]
    shoulder_pos: np.ndarray
    joint_low: np.ndarray
    joint_high: np.ndarray
    hand_radius: float
    handle_radius: float
    cup_radius: float
    eye_pos: np.ndarray
    handle_height: float

    @classmethod
    def from_mjcf(cls, path: str | None = None) -> Arm:
        import mujoco

        path = path or str(resources.files("mjx_reach.world") / "assets" / "arm.xml")
        m = mujoco.MjModel.from_xml_path(path)

        def ident(kind, name: str) -> int:
            return mujoco.mj_name2id(m, kind, name)

        geom, body = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY
        hand = ident(geom, "hand")
        return cls(
            link_lengths=(
                float(np.linalg.norm(m.body_pos[ident(body, "forearm")][:2])),
                float(np.linalg.norm(m.geom_pos[hand][:2])),
            ),
            shoulder_pos=np.array(m.body_pos[ident(body, "upper_arm")]),
            joint_low=np.array(m.jnt_range[:2, 0], np.float64),
            joint_high=np.array(m.jnt_range[:2, 1], np.float64),
            hand_radius=float(m.geom_size[hand, 0]),
            handle_radius=float(m.geom_size[ident(geom, "handle"), 0]),
            cup_radius=float(m.geom_size[ident(geom, "cup"), 0]),
            eye_pos=np.array(m.site_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "eye")]),
            handle_height=float(m.body_pos[ident(body, "handle")][2]),
        )

    def gaze_inside(self, geometry: GeometryParams, angles) -> np.ndarray:
        """[C] how far (grid spacings) each handle at ``angles`` (degrees) sits inside the
        eye map's window, which is drawn around the geometry's three canonical handles
        (:func:`gaze_window`); negative outside."""

        def gaze(handles):
            return np.stack(
                [
                    gaze_angles(self.eye_pos, np.array([x, y, self.handle_height]))
                    for x, y in handles
                ]
            )

        low, high = gaze_window(gaze(handle_positions(geometry, CANONICAL_ANGLES.values())))
        g = gaze(handle_positions(geometry, angles))
        scale = GAZE_MAP_SPACINGS / (high - low)
        return np.minimum((g - low) * scale, (high - g) * scale).min(axis=1)

    def reachable(self, handle_xy, cup_xy) -> bool:
        """Whether some posture within the joint ranges (a 241 x 241 grid) touches a
        handle at ``handle_xy`` [2] without touching a cup at ``cup_xy`` [2]."""
        s = np.linspace(self.joint_low[0], self.joint_high[0], 241)
        e = np.linspace(self.joint_low[1], self.joint_high[1], 241)
        q = np.stack(np.meshgrid(s, e, indexing="ij"), -1).reshape(-1, 2)
        upper, fore = self.link_lengths
        total = q[:, 0] + q[:, 1]
        hand = (
            np.stack(
                [
                    upper * np.cos(q[:, 0]) + fore * np.cos(total),
                    upper * np.sin(q[:, 0]) + fore * np.sin(total),
                ],
                -1,
            )
            + self.shoulder_pos[:2]
        )
        gap_handle = (
            np.linalg.norm(hand - handle_xy, axis=-1) - self.hand_radius - self.handle_radius
        )
        gap_cup = np.linalg.norm(hand - cup_xy, axis=-1) - self.hand_radius - self.cup_radius
        return bool(np.any((gap_handle < 0) & (gap_cup >= 0)))


def check_angles(angles: dict[str, float]) -> None:
    """:class:`GeometryError` if two conditions share an angle (modulo 360)."""
    seen: dict[float, str] = {}
    for name, angle in angles.items():
        key = round(float(angle) % 360.0, 9)
        if key in seen:
            raise GeometryError(
                f"conditions {seen[key]!r} and {name!r} are at the same angle ({angle:g} deg)",
                f"conditions.{name}.angle",
            )
        seen[key] = name


def check_geometry(
    arm: Arm, geometry: GeometryParams, angles: dict[str, float], trained=None, distinct=None
) -> None:
    """:class:`GeometryError` naming the first problem: two conditions at one angle, the
    cup over the shoulder, a handle inside the cup, a handle out of the arm's reach (no
    posture touches it without touching the cup), two of the ``trained`` conditions (names;
    default all) so close that their touch zones overlap, or a trained handle's gaze not
    :data:`GAZE_INSIDE_SPACINGS` inside the eye map's window. Only the conditions named in
    ``distinct`` (default all) must lie at distinct angles: a searched world may put one of
    its own handles where one of the paper's is."""
    check_angles(angles if distinct is None else {n: angles[n] for n in distinct})
    cup = np.array([geometry.cup_x, geometry.cup_y])
    clear_of_shoulder = arm.cup_radius + 0.05
    if np.linalg.norm(cup - arm.shoulder_pos[:2]) < clear_of_shoulder:
        raise GeometryError(
            f"cup_x, cup_y = ({geometry.cup_x:g}, {geometry.cup_y:g}) m puts the cup over the "
            f"shoulder (closer than {clear_of_shoulder:g} m)",
            "cup",
        )
    if geometry.handle_distance < arm.cup_radius:
        raise GeometryError(
            f"handle_distance = {geometry.handle_distance:g} m puts the handle inside the cup "
            f"(radius {arm.cup_radius:g} m)",
            "handle_distance",
        )
    handles = handle_positions(geometry, angles.values())
    for (name, angle), handle in zip(angles.items(), handles, strict=True):
        if not arm.reachable(handle, cup):
            raise GeometryError(
                f"the handle of {name!r} ({angle:g} deg) at ({handle[0]:.3f}, {handle[1]:.3f})"
                " m is out of the arm's reach",
                "geometry" if name in CANONICAL_ANGLES else f"conditions.{name}.angle",
            )
    trained = list(angles) if trained is None else list(trained)
    where = {name: handles[list(angles).index(name)] for name in trained}
    zone = 2 * (arm.hand_radius + arm.handle_radius)
    for i, first in enumerate(trained):
        for second in trained[i + 1 :]:
            gap = float(np.linalg.norm(where[first] - where[second]))
            if gap < zone:
                raise GeometryError(
                    f"the handles of {first!r} and {second!r} are {gap * 100:.1f} cm apart, "
                    f"closer than their touch zones allow ({zone * 100:.1f} cm: a hand on one "
                    "could touch the other)",
                    "geometry" if second in CANONICAL_ANGLES else f"conditions.{second}.angle",
                )
    inside = arm.gaze_inside(geometry, [angles[n] for n in trained])
    for name, spacings in zip(trained, inside, strict=True):
        if spacings < GAZE_INSIDE_SPACINGS:
            raise GeometryError(
                f"the handle of {name!r} ({angles[name]:g} deg) is seen {spacings:.1f} grid "
                f"spacings inside the eye map's window (which the three canonical handles "
                f"set), fewer than {GAZE_INSIDE_SPACINGS:g}",
                "geometry" if name in CANONICAL_ANGLES else f"conditions.{name}.angle",
            )
