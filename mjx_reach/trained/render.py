"""Pictures and videos of the arm: a pure drawing and encoding layer over NumPy arrays.

Nothing here imports JAX, nor of the package more than :mod:`mjx_reach.core.atomic` (to
write a video as every results file is written): the caller (the CLI, a notebook) runs the
agent, collects a :class:`Clip` of NumPy arrays and hands it over. Four layers:

* arm frames: :func:`arm_frames_mujoco` renders the MJCF with MuJoCo's own OpenGL renderer
  off-screen (EGL, else OSMesa; :class:`NoGLContextError` where neither gives a context), and
  :func:`arm_frames_2d` draws the same scene in 2-D with matplotlib (the fallback without
  GL); :func:`arm_frames` tries the first and falls back to the second;
* :func:`compose_frames` puts beside each arm frame the actor and critic gates (a bar per
  expert, in the expert's colour of :func:`expert_colors`), the simulated time, the trial
  and, once a trial has ended, its outcome, a key to the hand, handle and cup, and the
  clip's title;
* :func:`write_video` encodes ``.mp4`` (H.264, yuv420p, by imageio-ffmpeg's ffmpeg) or
  ``.gif`` (Pillow), all or nothing;
* figures: :func:`contact_sheet` (frames of one replicate reaching each handle) and
  :func:`policy_field_figure` (equilibrium-point arrows over the posture space, coloured by
  the actor expert on top).

Coordinates are the MJCF's: metres on the table plane, x to the robot's right, y ahead (the
robot faces +y), angles in radians counter-clockwise from +x; the pictures are seen from
above with x to the right and y up.
"""

from __future__ import annotations

import contextlib
import gc
import importlib.resources
import os
import subprocess
import sys
import textwrap
from collections.abc import Callable, Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

# MuJoCo picks its OpenGL backend when ``mujoco`` is first imported; headless, EGL is the one
# that works (Mesa's EGL runs on the CPU where there is no GPU). The contexts below are made
# explicitly, so this matters only to other users of ``mujoco.Renderer`` in the process.
_MUJOCO_GL_BEFORE = os.environ.get("MUJOCO_GL")
_PYOPENGL_PLATFORM_BEFORE = os.environ.get("PYOPENGL_PLATFORM")
os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Patch, Rectangle  # noqa: E402

OUTCOMES: tuple[str, ...] = ("handle", "cup", "time-out")
"""How a trial ends: the hand touched the handle, touched the cup, or time ran out."""

OUTCOME_COLORS: dict[str, str] = {"handle": "#006400", "cup": "#8b0000", "time-out": "#505050"}
"""Text colours of the outcomes (darker than the experts' colours, so never confused)."""

LINK_LENGTHS: tuple[float, float] = (0.15, 0.20)
"""Shoulder to elbow, elbow to hand centre (m), as in assets/arm.xml."""
JOINT_RANGE: tuple[tuple[float, float], tuple[float, float]] = ((-0.3, 1.6), (0.0, 2.4))
"""Shoulder and elbow ranges (rad), as in assets/arm.xml."""
TORSO: tuple[tuple[float, float], tuple[float, float]] = ((-0.22, -0.11), (0.20, 0.10))
"""Torso box seen from above: lower-left corner and (width, depth) (m), as in assets/arm.xml."""

# Colours of the MJCF's geoms, so that the two renderers agree.
TABLE_RGB = (0.9, 0.9, 0.85)
ARM_RGB = (0.75, 0.75, 0.8)
HAND_RGB = (0.95, 0.75, 0.6)
CUP_RGB = (0.3, 0.5, 0.9)
HANDLE_RGB = (0.9, 0.3, 0.2)
TORSO_RGB = (0.6, 0.6, 0.65)
HAND_RADIUS, CUP_RADIUS, HANDLE_RADIUS = 0.015, 0.025, 0.01
UPPER_ARM_RADIUS, FOREARM_RADIUS, WRIST_RADIUS = 0.022, 0.018, 0.011
FOREARM_CAPSULE_LENGTH = 0.14
"""Elbow to the end of the forearm's capsule (m); the wrist (drawn only) goes on to the hand."""

LEGEND: tuple[tuple[str, tuple[float, float, float], float], ...] = (
    ("hand", HAND_RGB, HAND_RADIUS),
    ("handle", HANDLE_RGB, HANDLE_RADIUS),
    ("cup", CUP_RGB, CUP_RADIUS),
)
"""What :func:`compose_frames`' key names, top to bottom: label, colour, radius (m)."""

_DPI = 100


class Clip(NamedTuple):
    """One replicate reaching, several trials back to back, one row per control step."""

    qpos: np.ndarray
    """[T, 2] shoulder and elbow angles (rad)."""
    handle_pos: np.ndarray
    """[T, 2] handle centre on the plane (m)."""
    cup_pos: np.ndarray
    """[2] cup centre on the plane (m)."""
    actor_gates: np.ndarray
    """[T, E] actor gate of each expert."""
    critic_gates: np.ndarray
    """[T, E] critic gate of each expert."""
    time: np.ndarray
    """[T] simulated seconds since the clip started."""
    trial: np.ndarray
    """[T] int: index into ``outcome`` of the trial each step belongs to."""
    outcome: list[str]
    """Per trial: "handle", "cup" or "time-out" (:data:`OUTCOMES`)."""
    title: str = ""
    """A line shown beside every frame, e.g. "cell 1a2b, two handles, 4E rank, seed 3"."""


class NoGLContextError(RuntimeError):
    """No OpenGL context could be made for off-screen rendering (no EGL, no OSMesa). The
    message is one line naming the backends tried; draw with :func:`arm_frames_2d` instead."""


NoGLContext = NoGLContextError
"""The same exception, by its shorter name."""


def default_model_path() -> str:
    """Path of the package's MJCF (the same as ``mjx_reach.world.env.default_model_path``,
    without importing JAX)."""
    return str(importlib.resources.files("mjx_reach.world") / "assets" / "arm.xml")


def expert_colors(n_experts: int) -> list[tuple[float, float, float]]:
    """One RGB colour per expert, the same in the gate bars and in the policy fields."""
    if n_experts < 1:
        raise ValueError(f"n_experts must be >= 1, got {n_experts}")
    name = "tab10" if n_experts <= 10 else "tab20"
    cmap = matplotlib.colormaps[name]
    if n_experts <= cmap.N:
        return [tuple(cmap(i)[:3]) for i in range(n_experts)]
    hsv = matplotlib.colormaps["hsv"]
    return [tuple(hsv(i / n_experts)[:3]) for i in range(n_experts)]


def check_clip(clip: Clip) -> int:
    """ValueError naming the field unless ``clip``'s arrays agree; returns T."""
    qpos = np.asarray(clip.qpos)
    if qpos.ndim != 2 or qpos.shape[1] != 2 or qpos.shape[0] < 1:
        raise ValueError(f"clip.qpos must be [T, 2] with T >= 1, got shape {qpos.shape}")
    T = qpos.shape[0]
    if np.asarray(clip.handle_pos).shape != (T, 2):
        raise ValueError(f"clip.handle_pos must be [{T}, 2], got {np.shape(clip.handle_pos)}")
    if np.asarray(clip.cup_pos).shape != (2,):
        raise ValueError(f"clip.cup_pos must be [2], got {np.shape(clip.cup_pos)}")
    actor, critic = np.asarray(clip.actor_gates), np.asarray(clip.critic_gates)
    if actor.ndim != 2 or actor.shape[0] != T or actor.shape[1] < 1:
        raise ValueError(f"clip.actor_gates must be [{T}, E], got {actor.shape}")
    if critic.shape != actor.shape:
        raise ValueError(f"clip.critic_gates must be {actor.shape}, got {critic.shape}")
    if np.asarray(clip.time).shape != (T,):
        raise ValueError(f"clip.time must be [{T}], got {np.shape(clip.time)}")
    trial = np.asarray(clip.trial)
    if trial.shape != (T,) or not np.issubdtype(trial.dtype, np.integer):
        raise ValueError(f"clip.trial must be [{T}] integers, got {trial.dtype} {trial.shape}")
    n = len(clip.outcome)
    if trial.min() < 0 or trial.max() >= n:
        raise ValueError(f"clip.trial must index clip.outcome (0..{n - 1}), got {trial.min()}..")
    bad = [o for o in clip.outcome if o not in OUTCOMES]
    if bad:
        raise ValueError(f"clip.outcome entries must be one of {OUTCOMES}, got {bad[0]!r}")
    return T


def _check_frames(frames, name: str = "frames") -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] < 1:
        raise ValueError(f"{name} must be [T, H, W, 3] with T >= 1, got shape {frames.shape}")
    if frames.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {frames.dtype}")
    return frames


def hand_position(qpos, link_lengths=LINK_LENGTHS, shoulder=(0.0, 0.0)) -> np.ndarray:
    """Hand centre [..., 2] of postures ``qpos`` [..., 2] (planar two-link kinematics)."""
    q = np.asarray(qpos, float)
    a = q[..., 0]
    b = a + q[..., 1]
    return np.stack(
        [
            shoulder[0] + link_lengths[0] * np.cos(a) + link_lengths[1] * np.cos(b),
            shoulder[1] + link_lengths[0] * np.sin(a) + link_lengths[1] * np.sin(b),
        ],
        axis=-1,
    )


def _workspace_outline(link_lengths, shoulder, joint_range, n: int = 64) -> np.ndarray:
    """Boundary [4n, 2] of the hand's reachable set: the four joint-limit arcs, in order."""
    (s0, s1), (e0, e1) = joint_range
    s, e = np.linspace(s0, s1, n), np.linspace(e0, e1, n)
    edges = [
        np.stack([s, np.full(n, e0)], -1),
        np.stack([np.full(n, s1), e], -1),
        np.stack([s[::-1], np.full(n, e1)], -1),
        np.stack([np.full(n, s0), e[::-1]], -1),
    ]
    return hand_position(np.concatenate(edges), link_lengths, shoulder)


def view_2d(
    width: int = 480,
    height: int = 480,
    link_lengths=LINK_LENGTHS,
    shoulder=(0.0, 0.0),
    joint_range=JOINT_RANGE,
    torso=TORSO,
    margin: float = 0.04,
) -> tuple[float, float, float, float]:
    """The plane's rectangle (x0, x1, y0, y1) (m) that :func:`arm_frames_2d` shows: the
    reachable set and the torso plus ``margin``, widened to the frame's aspect ratio. It
    depends on the arm alone, so frames of different clips line up."""
    q1 = np.linspace(*joint_range[0], 48)
    q2 = np.linspace(*joint_range[1], 48)
    pts = [hand_position(np.stack(np.meshgrid(q1, q2), -1).reshape(-1, 2), link_lengths, shoulder)]
    pts.append(np.asarray([shoulder], float))
    if torso is not None:
        (tx, ty), (tw, td) = torso
        pts.append(np.asarray([[tx, ty], [tx + tw, ty + td]], float))
    pts = np.concatenate(pts)
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    centre, span = (lo + hi) / 2, hi - lo
    scale = max(span[0] / width, span[1] / height)  # metres per pixel
    half = np.array([width, height]) * scale / 2
    return (centre[0] - half[0], centre[0] + half[0], centre[1] - half[1], centre[1] + half[1])


def world_to_pixel_2d(xy, view: tuple[float, float, float, float], width: int, height: int):
    """(column, row) pixel coordinates [..., 2] (float; pixel centres at +0.5) of plane
    points ``xy`` [..., 2] in a frame of :func:`arm_frames_2d` showing ``view``."""
    x0, x1, y0, y1 = view
    xy = np.asarray(xy, float)
    col = (xy[..., 0] - x0) / (x1 - x0) * width
    row = (y1 - xy[..., 1]) / (y1 - y0) * height
    return np.stack([col, row], axis=-1)


def _figure(width: int, height: int, facecolor="white") -> tuple[Figure, FigureCanvasAgg]:
    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI, facecolor=facecolor)
    return fig, FigureCanvasAgg(fig)


def _grab(canvas: FigureCanvasAgg) -> np.ndarray:
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def arm_frames_2d(
    clip: Clip,
    link_lengths=LINK_LENGTHS,
    shoulder=(0.0, 0.0),
    joint_range=JOINT_RANGE,
    width: int = 480,
    height: int = 480,
    torso=TORSO,
) -> np.ndarray:
    """The scene of each step drawn from above with matplotlib: [T, H, W, 3] uint8.

    Links as thick round-capped lines (the MJCF's capsule radii: the forearm's capsule
    0.14 m long, then the thinner wrist to the hand), the hand a circle of radius 0.015 m at
    the planar kinematics' hand centre, the cup (0.025 m) at
    ``clip.cup_pos``, the handle (0.01 m) at ``clip.handle_pos[t]``, the torso box, and the
    hand's reachable set (joint ranges) as a dashed outline. The plane region shown is
    :func:`view_2d`; :func:`world_to_pixel_2d` maps plane points to pixels.
    """
    T = check_clip(clip)
    view = view_2d(width, height, link_lengths, shoulder, joint_range, torso)
    fig, canvas = _figure(width, height, facecolor=TABLE_RGB)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_xlim(view[0], view[1])
    ax.set_ylim(view[2], view[3])
    points_per_metre = width / (view[1] - view[0]) * 72 / _DPI

    outline = _workspace_outline(link_lengths, shoulder, joint_range)
    ax.plot(outline[:, 0], outline[:, 1], ls="--", lw=0.8, color="0.6", zorder=1)
    if torso is not None:
        ax.add_patch(Rectangle(torso[0], *torso[1], color=TORSO_RGB, zorder=1))
    cup = np.asarray(clip.cup_pos, float)
    ax.add_patch(Circle(tuple(cup), CUP_RADIUS, color=CUP_RGB, zorder=2))
    handle = Circle((0, 0), HANDLE_RADIUS, color=HANDLE_RGB, zorder=3)
    ax.add_patch(handle)
    (upper,) = ax.plot([], [], lw=2 * UPPER_ARM_RADIUS * points_per_metre, color=ARM_RGB)
    (fore,) = ax.plot([], [], lw=2 * FOREARM_RADIUS * points_per_metre, color=ARM_RGB)
    (wrist,) = ax.plot([], [], lw=2 * WRIST_RADIUS * points_per_metre, color=ARM_RGB)
    for line in (upper, fore, wrist):
        line.set_solid_capstyle("round")
        line.set_zorder(4)
    ax.add_patch(Circle(tuple(shoulder), 0.006, color="0.3", zorder=5))
    hand = Circle((0, 0), HAND_RADIUS, color=HAND_RGB, zorder=6)
    ax.add_patch(hand)

    qpos = np.asarray(clip.qpos, float)
    handle_pos = np.asarray(clip.handle_pos, float)
    elbow = np.stack(
        [
            shoulder[0] + link_lengths[0] * np.cos(qpos[:, 0]),
            shoulder[1] + link_lengths[0] * np.sin(qpos[:, 0]),
        ],
        -1,
    )
    hands = hand_position(qpos, link_lengths, shoulder)
    # The forearm's capsule stops short of the hand, as in the MJCF; the wrist bridges it.
    reach = min(FOREARM_CAPSULE_LENGTH / link_lengths[1], 1.0)
    wrists = elbow + reach * (hands - elbow)
    out = np.empty((T, height, width, 3), np.uint8)
    for t in range(T):
        upper.set_data([shoulder[0], elbow[t, 0]], [shoulder[1], elbow[t, 1]])
        fore.set_data([elbow[t, 0], wrists[t, 0]], [elbow[t, 1], wrists[t, 1]])
        wrist.set_data([wrists[t, 0], hands[t, 0]], [wrists[t, 1], hands[t, 1]])
        hand.set_center(tuple(hands[t]))
        handle.set_center(tuple(handle_pos[t]))
        canvas.draw()
        out[t] = np.asarray(canvas.buffer_rgba())[..., :3]
    return out


# ---------------------------------------------------------------------------------------
# MuJoCo


def _purge_opengl() -> None:
    for name in [m for m in sys.modules if m == "OpenGL" or m.startswith("OpenGL.")]:
        del sys.modules[name]


def _gl_context(width: int, height: int):
    """An off-screen OpenGL context, made current: MUJOCO_GL's backend if it names egl or
    osmesa, else EGL then OSMesa. NoGLContextError (one line) if none can be made.

    MuJoCo's own choice (``mujoco.gl_context``, made when ``mujoco`` was first imported,
    GLFW if MUJOCO_GL was unset then) is bypassed, so importing ``mujoco`` before this
    module does not matter."""
    requested = os.environ.get("MUJOCO_GL", "").lower().strip()
    if _MUJOCO_GL_BEFORE is None and requested == "egl":
        requested = ""  # set by this module's import, not a choice: OSMesa may follow
    backends = [requested] if requested in ("egl", "osmesa") else ["egl", "osmesa"]
    errors = []
    hook = sys.unraisablehook
    # A half-made mujoco GLContext complains from __del__; the one-line error says it all.
    sys.unraisablehook = lambda unraisable: None
    try:
        for backend in backends:
            ctx = None
            try:
                if backend == "egl":
                    from mujoco.egl import GLContext
                else:
                    from mujoco.osmesa import GLContext
                ctx = GLContext(width, height)
                ctx.make_current()
                return ctx
            except Exception as err:  # noqa: BLE001 - every failure means "not this one"
                if ctx is not None:
                    with contextlib.suppress(Exception):
                        ctx.free()
                first = (str(err).strip().splitlines() or [""])[0]
                first = first if len(first) <= 90 else first[:89] + "..."
                errors.append(f"{backend}: {type(err).__name__}: {first}")
                if _PYOPENGL_PLATFORM_BEFORE is None:
                    # PyOpenGL fixes its platform (set by mujoco.egl / mujoco.osmesa) at first
                    # import; that platform failed, so forget it and let the next one choose.
                    _purge_opengl()
                    for mod in [
                        m for m in sys.modules if m.startswith(("mujoco.egl", "mujoco.osmesa"))
                    ]:
                        del sys.modules[mod]
                    os.environ.pop("PYOPENGL_PLATFORM", None)
        gc.collect()
    finally:
        sys.unraisablehook = hook
    raise NoGLContextError("no OpenGL context for MuJoCo's renderer (" + "; ".join(errors) + ")")


def _place_body(model, data, name: str, xy) -> None:
    import mujoco

    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if body < 0:
        raise ValueError(f"the MJCF has no body named {name!r}")
    mocap = int(model.body_mocapid[body])
    if mocap >= 0:
        data.mocap_pos[mocap, :2] = xy
    else:
        model.body_pos[body, :2] = xy


def _mocap_z(model, name: str) -> float:
    import mujoco

    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    return float(model.body_pos[body, 2]) if body >= 0 else 0.0


def arm_frames_mujoco(
    clip: Clip,
    model_path: str | os.PathLike | None = None,
    width: int = 480,
    height: int = 480,
    *,
    shadows: bool = False,
    lookat=None,
    distance: float = 0.95,
    elevation: float = -70.0,
    azimuth: float = 90.0,
) -> np.ndarray:
    """The scene of each step rendered by MuJoCo (``mjr_render``, the renderer behind
    ``mujoco.Renderer``) off-screen: [T, H, W, 3] uint8.

    Loads the MJCF (the package's by default), places the handle (a mocap body) and the cup
    (a mocap body, or a fixed body whose ``body_pos`` is set) at the clip's plane positions
    with z as in the MJCF, sets ``qpos``, runs ``mj_forward`` and renders from a free camera
    behind the robot looking down on the table (``lookat`` defaults to the centre of
    :func:`view_2d`'s region). Sites are hidden (the eye would cover the shoulder); shadows
    are off by default (five times cheaper with the software renderer).

    The context is made explicitly (EGL, else OSMesa: see :class:`NoGLContextError`), so this
    works whichever backend ``import mujoco`` chose for ``mujoco.Renderer``.
    """
    import mujoco

    T = check_clip(clip)
    model = mujoco.MjModel.from_xml_path(str(model_path or default_model_path()))
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    if model.nq != 2:
        raise ValueError(f"expected a 2-DOF arm (nq = 2), the MJCF has nq = {model.nq}")

    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    if lookat is None:
        x0, x1, y0, y1 = view_2d(width, height)
        lookat = ((x0 + x1) / 2, (y0 + y1) / 2, 0.0)
    camera.lookat[:] = lookat
    camera.distance, camera.elevation, camera.azimuth = distance, elevation, azimuth
    option = mujoco.MjvOption()
    option.sitegroup[:] = 0
    perturb = mujoco.MjvPerturb()
    viewport = mujoco.MjrRect(0, 0, width, height)

    ctx = _gl_context(width, height)
    context = None
    try:
        scene = mujoco.MjvScene(model, maxgeom=1000)
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
        _place_body(model, data, "cup", np.asarray(clip.cup_pos, float))
        qpos = np.asarray(clip.qpos, float)
        handle_pos = np.asarray(clip.handle_pos, float)
        out = np.empty((T, height, width, 3), np.uint8)
        buffer = np.empty((height, width, 3), np.uint8)
        for t in range(T):
            data.qpos[:] = qpos[t]
            _place_body(model, data, "handle", handle_pos[t])
            mujoco.mj_forward(model, data)
            mujoco.mjv_updateScene(
                model, data, option, perturb, camera, mujoco.mjtCatBit.mjCAT_ALL, scene
            )
            mujoco.mjr_render(viewport, scene, context)
            mujoco.mjr_readPixels(buffer, None, viewport, context)
            out[t] = buffer[::-1]
        return out
    finally:
        if context is not None:
            context.free()
        ctx.free()


def arm_frames(
    clip: Clip,
    width: int = 480,
    height: int = 480,
    *,
    prefer: str = "mujoco",
    model_path=None,
    on_fallback: Callable[[str], None] | None = None,
) -> tuple[np.ndarray, str]:
    """Arm frames and the renderer that made them ("mujoco" or "2d"): MuJoCo's unless
    ``prefer="2d"`` or no GL context can be made, then the 2-D drawing, after calling
    ``on_fallback`` with a one-line reason."""
    if prefer not in ("mujoco", "2d"):
        raise ValueError(f"prefer must be 'mujoco' or '2d', got {prefer!r}")
    if prefer == "mujoco":
        try:
            return arm_frames_mujoco(clip, model_path, width, height), "mujoco"
        except NoGLContextError as err:
            if on_fallback is not None:
                on_fallback(f"{err}; drawing the arm in 2-D instead")
    return arm_frames_2d(clip, width=width, height=height), "2d"


# ---------------------------------------------------------------------------------------
# Composition


def _trial_ends(trial: np.ndarray, n_trials: int) -> np.ndarray:
    """Last step index of each trial [n_trials] (-1 for a trial with no step)."""
    ends = np.full(n_trials, -1)
    np.maximum.at(ends, trial, np.arange(len(trial)))
    return ends


def compose_frames(
    arm_frames: np.ndarray,
    clip: Clip,
    fps: float = 20,
    *,
    panel_width: int | None = None,
    history: int = 6,
) -> np.ndarray:
    """Each arm frame with a panel to its right: [T, H, W + panel_width, 3] uint8 (the total
    width rounded up to even). The panel shows the clip's title, the simulated time
    ("t = 1.25 s", and the playback speed at ``fps``), the trial ("trial 2 of 5"), the
    outcomes of the last ``history`` trials that have ended (a trial's outcome appears at its
    last step), a key naming the shapes (:data:`LEGEND`: hand, handle and cup, each a disc
    of its colour, sized as the shapes are), and the actor and critic gates as two groups of
    E bars on [0, 1], each bar in its expert's colour (:func:`expert_colors`)."""
    arm_frames = _check_frames(arm_frames, "arm_frames")
    T = check_clip(clip)
    if arm_frames.shape[0] != T:
        raise ValueError(f"arm_frames has {arm_frames.shape[0]} frames, the clip {T} steps")
    _, H, W, _ = arm_frames.shape
    Wp = int(panel_width or round(0.8 * H))
    Wp += (W + Wp) % 2
    E = np.shape(clip.actor_gates)[1]
    actor = np.asarray(clip.actor_gates, float)
    critic = np.asarray(clip.critic_gates, float)
    times = np.asarray(clip.time, float)
    trial = np.asarray(clip.trial)
    n_trials = len(clip.outcome)
    ends = _trial_ends(trial, n_trials)
    dt = float(np.median(np.diff(times))) if T > 1 else 0.0
    speed = f"  (x{dt * fps:.2g})" if dt > 0 else ""

    fig, canvas = _figure(Wp, H)
    fs = max(6.0, 9.0 * H / 480)
    chars = max(10, int(Wp / (0.62 * fs * _DPI / 72)))
    title = "\n".join(textwrap.wrap(clip.title, chars)[:3])
    fig.text(0.04, 0.985, title, fontsize=fs, va="top", ha="left", weight="bold")
    time_text = fig.text(0.04, 0.80, "", fontsize=fs * 1.15, va="top", family="monospace")
    trial_text = fig.text(0.04, 0.74, "", fontsize=fs * 1.15, va="top")
    history_texts = [
        fig.text(0.56, 0.80 - 0.045 * i, "", fontsize=fs * 0.95, va="top") for i in range(history)
    ]
    # The key, in the free space left of the outcomes: the frames show three discs that only
    # their colours tell apart.
    from matplotlib.lines import Line2D

    key = [
        Line2D([], [], ls="none", marker="o", color=rgb, ms=fs * radius / HAND_RADIUS, label=name)
        for name, rgb, radius in LEGEND
    ]
    fig.legend(
        handles=key,
        loc="upper left",
        bbox_to_anchor=(0.02, 0.69),
        frameon=False,
        fontsize=fs,
        handletextpad=0.3,
        labelspacing=0.4,
        borderaxespad=0.0,
    )
    colors = expert_colors(E)
    bars = []
    for k, (name, left) in enumerate((("actor gates", 0.10), ("critic gates", 0.58))):
        ax = fig.add_axes((left, 0.08, 0.36, 0.36 if history else 0.5))
        ax.set_ylim(0, 1.02)
        ax.set_xlim(-0.6, E - 0.4)
        ax.set_title(name, fontsize=fs)
        ax.set_xticks(range(E), [str(i) for i in range(E)], fontsize=fs * 0.85)
        ax.set_yticks([0, 0.5, 1], ["0", ".5", "1"] if k == 0 else [], fontsize=fs * 0.85)
        ax.tick_params(length=2, pad=1)
        ax.set_xlabel("expert", fontsize=fs * 0.85, labelpad=1)
        bars.append(ax.bar(range(E), np.zeros(E), width=0.8, color=colors))

    # Blitting: the static panel is drawn once; each frame redraws only what changes.
    dynamic = [*bars[0], *bars[1], time_text, trial_text, *history_texts]
    for artist in dynamic:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    out = np.empty((T, H, W + Wp, 3), np.uint8)
    out[:, :, :W] = arm_frames
    for t in range(T):
        for rect, value in zip(bars[0], actor[t], strict=True):
            rect.set_height(value)
        for rect, value in zip(bars[1], critic[t], strict=True):
            rect.set_height(value)
        time_text.set_text(f"t = {times[t]:.2f} s{speed}")
        trial_text.set_text(f"trial {trial[t] + 1} of {n_trials}")
        done = [j for j in range(n_trials) if 0 <= ends[j] <= t][-history:] if history else []
        for i, label in enumerate(history_texts):
            if i < len(done):
                j = done[i]
                label.set_text(f"trial {j + 1}: {clip.outcome[j]}")
                label.set_color(OUTCOME_COLORS[clip.outcome[j]])
            else:
                label.set_text("")
        canvas.restore_region(background)
        for artist in dynamic:
            fig.draw_artist(artist)
        out[t, :, W:] = np.asarray(canvas.buffer_rgba())[..., :3]
    return out


# ---------------------------------------------------------------------------------------
# Encoding


def _even(frames: np.ndarray) -> np.ndarray:
    """Frames padded (edge pixels repeated) to even height and width (yuv420p needs them)."""
    _, H, W, _ = frames.shape
    if H % 2 or W % 2:
        frames = np.pad(frames, ((0, 0), (0, H % 2), (0, W % 2), (0, 0)), mode="edge")
    return frames


def _write_mp4(frames: np.ndarray, path: str, fps: float) -> None:
    import imageio_ffmpeg

    frames = np.ascontiguousarray(_even(frames))
    _, H, W, _ = frames.shape
    command = [
        imageio_ffmpeg.get_ffmpeg_exe(),
        "-y",
        "-v",
        "error",
        *("-f", "rawvideo", "-vcodec", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{W}x{H}"),
        *("-r", str(Fraction(fps).limit_denominator()), "-i", "-", "-an"),
        # crf 10: imageio's quality 8 of 10, which this encoder used before
        *("-vcodec", "libx264", "-pix_fmt", "yuv420p", "-crf", "10"),
        path,
    ]
    # ffmpeg is started here, not through imageio-ffmpeg's writer: that passes
    # preexec_fn=os.setpgrp (to keep a Ctrl-C from ffmpeg), and any preexec_fn makes
    # subprocess fork() the whole, multithreaded (JAX, XLA) process and run its at-fork
    # handlers, JAX's among them, which warns that the child may deadlock. process_group=0
    # has the child call setpgid itself, so CPython uses vfork() + exec: nothing of the
    # parent's threads or locks is copied and no at-fork handler runs.
    process = subprocess.Popen(command, stdin=subprocess.PIPE, process_group=0)
    try:
        # communicate: writes every frame, closes stdin, waits; a BrokenPipeError (ffmpeg
        # gave up early) is left for the exit status to report.
        process.communicate(frames.reshape(-1).data)
    except BaseException:
        process.kill()
        process.wait()
        with contextlib.suppress(OSError):
            process.stdin.close()
        raise
    if process.returncode != 0:
        raise RuntimeError(
            f"ffmpeg exited with status {process.returncode} encoding {path!r} "
            "(its message, if any, is above)"
        )


def _write_gif(frames: np.ndarray, path: str, fps: float) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, frames, plugin="pillow", extension=".gif", duration=1000.0 / fps, loop=0)


_ENCODERS: dict[str, Callable[[np.ndarray, str, float], None]] = {
    ".mp4": _write_mp4,
    ".gif": _write_gif,
}


def write_video(frames, path: str | os.PathLike, fps: float = 20) -> Path:
    """Encode ``frames`` [T, H, W, 3] uint8 at ``fps`` to ``path``: ``.mp4`` (H.264,
    yuv420p; an odd height or width is padded by one edge pixel) or ``.gif`` (looping).
    Encodes to a temporary file in the same directory and moves it into place, so ``path``
    is never a half-written video (a failure leaves an earlier file there untouched); the
    video gets the mode of the other files :mod:`mjx_reach.core.atomic` writes.

    ValueError for another suffix; FileNotFoundError (one line) if the directory does not
    exist, both before any encoding. Returns the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _ENCODERS:
        raise ValueError(
            f"unsupported video suffix {path.suffix!r} in {str(path)!r} (use .mp4 or .gif)"
        )
    if not path.parent.is_dir():
        raise FileNotFoundError(f"no such directory for the video: {str(path.parent)!r}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    frames = _check_frames(frames)
    # Through the results' own atomic writer, so that the video gets the mode every other
    # file there has (0666 less the umask), not mkstemp's 0600.
    from mjx_reach.core.atomic import atomic_path

    with atomic_path(path, f".tmp{suffix}") as tmp:
        _ENCODERS[suffix](frames, str(tmp), fps)
    return path


# ---------------------------------------------------------------------------------------
# Figures


def contact_sheet(
    frames_per_condition: Mapping[str, np.ndarray],
    title: str = "",
    *,
    column_labels: Sequence[str] | None = None,
    cell_inches: float = 1.8,
) -> Figure:
    """Frames of one replicate reaching each handle: a row per condition (labelled with its
    key), the K frames the caller chose (e.g. evenly spaced over a trial) left to right,
    optional ``column_labels`` (e.g. "t = 0.5 s") over the top row. Rows with fewer frames
    than the longest leave their last cells empty. A matplotlib Figure (no pyplot)."""
    if not frames_per_condition:
        raise ValueError("frames_per_condition is empty")
    rows = {
        name: _check_frames(f, f"frames_per_condition[{name!r}]")
        for name, f in frames_per_condition.items()
    }
    K = max(f.shape[0] for f in rows.values())
    if column_labels is not None and len(column_labels) != K:
        raise ValueError(f"column_labels has {len(column_labels)} entries, the sheet {K} columns")
    h, w = next(iter(rows.values())).shape[1:3]
    C = len(rows)
    top = (0.4 if title else 0.05) + (0.25 if column_labels is not None else 0.0)
    fig = Figure(
        figsize=(K * cell_inches + 0.4, C * cell_inches * h / w + top + 0.1),
        dpi=_DPI,
        layout="constrained",
    )
    fig.get_layout_engine().set(w_pad=0.02, h_pad=0.02, wspace=0.01, hspace=0.01)
    FigureCanvasAgg(fig)
    axes = fig.subplots(C, K, squeeze=False)
    for r, (name, frames) in enumerate(rows.items()):
        for k in range(K):
            ax = axes[r, k]
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if k < frames.shape[0]:
                ax.imshow(frames[k], interpolation="antialiased")
            if k == 0:
                ax.set_ylabel(name)
            if r == 0 and column_labels is not None:
                ax.set_title(column_labels[k], fontsize=9)
    if title:
        fig.suptitle(title)
    return fig


def policy_field_figure(
    postures,
    equilibrium_points,
    top_expert,
    conditions: Sequence[str],
    n_experts: int,
    title: str = "",
    *,
    handle_postures=None,
    joint_range=JOINT_RANGE,
    arrow_scale: float = 1.0,
) -> Figure:
    """The actor's policy over the posture space, a panel per condition.

    ``postures`` [G, G, 2] (rad) is the grid of postures (shoulder, elbow);
    ``equilibrium_points`` [C, G, G, 2] (rad) the actor's noise-free EP at each posture in
    each condition; ``top_expert`` [C, G, G] int the actor expert with the largest gate
    there. Each panel (shoulder on x, elbow on y, the joint ranges as limits) draws an arrow
    from each posture along EP - posture, its tip at the EP when ``arrow_scale`` is 1
    (arrows are drawn ``arrow_scale`` times as long), coloured by the top expert (the
    colours of :func:`expert_colors`, legend "expert 0..E-1"); ``handle_postures`` [C, 2],
    if given, marks each condition's posture that touches the handle (a black star).
    A matplotlib Figure (no pyplot)."""
    postures = np.asarray(postures, float)
    eps = np.asarray(equilibrium_points, float)
    top = np.asarray(top_expert)
    C = len(conditions)
    if postures.ndim != 3 or postures.shape[-1] != 2:
        raise ValueError(f"postures must be [G, G, 2], got {postures.shape}")
    grid = postures.shape[:2]
    if eps.shape != (C, *grid, 2):
        raise ValueError(
            f"equilibrium_points must be [{C}, {grid[0]}, {grid[1]}, 2], got {eps.shape}"
        )
    if top.shape != (C, *grid):
        raise ValueError(f"top_expert must be [{C}, {grid[0]}, {grid[1]}], got {top.shape}")
    if not np.issubdtype(top.dtype, np.integer) or top.min() < 0 or top.max() >= n_experts:
        raise ValueError(f"top_expert must be integers in 0..{n_experts - 1}")
    if handle_postures is not None:
        handle_postures = np.asarray(handle_postures, float)
        if handle_postures.shape != (C, 2):
            raise ValueError(f"handle_postures must be [{C}, 2], got {handle_postures.shape}")
    if not arrow_scale > 0:
        raise ValueError(f"arrow_scale must be positive, got {arrow_scale}")

    colors = expert_colors(n_experts)
    cmap = ListedColormap(colors)
    norm = BoundaryNorm(np.arange(-0.5, n_experts + 0.5), n_experts)
    panel = 3.0
    fig = Figure(figsize=(panel * C + 0.6, panel + 0.9), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, C, squeeze=False, sharex=True, sharey=True)[0]
    (s0, s1), (e0, e1) = joint_range
    pad = 0.05 * max(s1 - s0, e1 - e0)
    X, Y = postures[..., 0], postures[..., 1]
    for c, ax in enumerate(axes):
        U, V = eps[c, ..., 0] - X, eps[c, ..., 1] - Y
        ok = np.isfinite(U) & np.isfinite(V)
        ax.quiver(
            X[ok],
            Y[ok],
            U[ok],
            V[ok],
            top[c][ok],
            cmap=cmap,
            norm=norm,
            angles="xy",
            scale_units="xy",
            scale=1.0 / arrow_scale,
            width=0.006,
        )
        if handle_postures is not None:
            ax.plot(*handle_postures[c], marker="*", ms=13, color="k", mec="w", ls="none")
        ax.add_patch(Rectangle((s0, e0), s1 - s0, e1 - e0, fill=False, ls=":", ec="0.6"))
        ax.set_xlim(s0 - pad, s1 + pad)
        ax.set_ylim(e0 - pad, e1 + pad)
        ax.set_aspect("equal")
        ax.set_title(conditions[c])
        ax.set_xlabel("shoulder (rad)")
        if c == 0:
            ax.set_ylabel("elbow (rad)")
    handles = [Patch(color=colors[i], label=f"expert {i}") for i in range(n_experts)]
    if handle_postures is not None:
        from matplotlib.lines import Line2D

        handles.append(
            Line2D([], [], marker="*", ms=11, color="k", ls="none", label="handle posture")
        )
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncol=min(len(handles), 6),
        frameon=False,
        fontsize=8,
    )
    if title:
        fig.suptitle(title)
    return fig


__all__ = [
    "CUP_RGB",
    "HAND_RGB",
    "HANDLE_RGB",
    "JOINT_RANGE",
    "LEGEND",
    "LINK_LENGTHS",
    "OUTCOMES",
    "Clip",
    "NoGLContext",
    "NoGLContextError",
    "arm_frames",
    "arm_frames_2d",
    "arm_frames_mujoco",
    "check_clip",
    "compose_frames",
    "contact_sheet",
    "default_model_path",
    "expert_colors",
    "hand_position",
    "policy_field_figure",
    "view_2d",
    "world_to_pixel_2d",
    "write_video",
]
