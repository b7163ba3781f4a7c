"""The drawing and encoding layer (mjx_reach.trained.render): hand-checkable pixels, not only
shapes."""

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_reach.trained import render

SHOULDER_RANGE, ELBOW_RANGE = (-0.3, 1.6), (0.0, 2.4)


def rgb255(rgb) -> np.ndarray:
    return np.round(np.asarray(rgb) * 255).astype(np.uint8)


def make_clip(
    qpos,
    handle_pos=None,
    cup_pos=(0.04, 0.25),
    gates=None,
    critic=None,
    trial=None,
    outcome=None,
    title="test clip",
) -> render.Clip:
    qpos = np.asarray(qpos, float)
    T = len(qpos)
    if handle_pos is None:
        handle_pos = np.tile([0.08, 0.25], (T, 1))
    if gates is None:
        gates = np.full((T, 2), 0.5)
    if critic is None:
        critic = np.zeros_like(gates)
    if trial is None:
        trial = np.zeros(T, int)
    if outcome is None:
        outcome = ["time-out"] * (int(np.max(trial)) + 1)
    return render.Clip(
        qpos,
        np.asarray(handle_pos, float),
        np.asarray(cup_pos, float),
        np.asarray(gates, float),
        np.asarray(critic, float),
        np.arange(T) * 0.05,
        np.asarray(trial),
        list(outcome),
        title,
    )


def centroid_of(frame: np.ndarray, rgb, tolerance: int = 1) -> tuple[np.ndarray, int]:
    """(column, row) centre of the pixels of colour ``rgb`` (pixel centres at +0.5; Agg
    rounds 229.5 down), and their number."""
    diff = np.abs(frame.astype(int) - rgb255(rgb).astype(int)).max(-1)
    rows, cols = np.nonzero(diff <= tolerance)
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5]), len(rows)


# --- 2-D frames -------------------------------------------------------------------------


def test_2d_hand_pixel_is_where_forward_kinematics_puts_it():
    postures = [(0.0, 0.0), (np.pi / 2, 0.0), (0.5, 1.2), (1.0, 2.0), (-0.3, 0.4)]
    W, H = 480, 360
    frames = render.arm_frames_2d(
        make_clip(postures, handle_pos=np.full((5, 2), -5.0)), width=W, height=H
    )
    assert frames.shape == (5, H, W, 3) and frames.dtype == np.uint8
    view = render.view_2d(W, H)
    metres_per_pixel = (view[1] - view[0]) / W
    assert metres_per_pixel == pytest.approx((view[3] - view[2]) / H)  # square pixels
    for (q1, q2), frame in zip(postures, frames, strict=True):
        # Shoulder at the origin, links 0.15 and 0.20 m.
        x = 0.15 * np.cos(q1) + 0.20 * np.cos(q1 + q2)
        y = 0.15 * np.sin(q1) + 0.20 * np.sin(q1 + q2)
        expected = render.world_to_pixel_2d([x, y], view, W, H)
        found, n = centroid_of(frame, render.HAND_RGB)
        np.testing.assert_allclose(found, expected, atol=1.0)
        # The disc of radius 0.015 m, less its anti-aliased rim.
        radius_px = render.HAND_RADIUS / metres_per_pixel
        assert 0.7 * np.pi * radius_px**2 < n < 1.05 * np.pi * radius_px**2
    # (0, 0) is the arm stretched along +x: the hand 0.35 m right of the shoulder.
    np.testing.assert_allclose(
        render.world_to_pixel_2d([0.35, 0.0], view, W, H),
        render.world_to_pixel_2d([0.0, 0.0], view, W, H) + [0.35 / metres_per_pixel, 0.0],
    )


def test_2d_cup_and_handle_where_the_clip_puts_them():
    clip = make_clip(
        [(0.0, 0.0), (0.0, 0.0)], handle_pos=[[0.10, 0.25], [-0.05, 0.30]], cup_pos=(0.02, 0.22)
    )
    frames = render.arm_frames_2d(clip, width=400, height=400)
    view = render.view_2d(400, 400)
    for t in range(2):
        found, _ = centroid_of(frames[t], render.HANDLE_RGB)
        np.testing.assert_allclose(
            found, render.world_to_pixel_2d(clip.handle_pos[t], view, 400, 400), atol=1.0
        )
        found, _ = centroid_of(frames[t], render.CUP_RGB)
        np.testing.assert_allclose(
            found, render.world_to_pixel_2d(clip.cup_pos, view, 400, 400), atol=1.0
        )


def test_2d_same_posture_same_frame():
    frames = render.arm_frames_2d(
        make_clip([(0.3, 0.9), (1.2, 0.4), (0.3, 0.9)]), width=200, height=200
    )
    assert np.array_equal(frames[0], frames[2])
    assert not np.array_equal(frames[0], frames[1])


def test_2d_wrist_joins_the_forearm_to_the_hand_as_in_the_mjcf():
    # The arm stretched along +x: elbow at x = 0.15, the forearm's capsule to 0.29 (its cap to
    # 0.308), the wrist on to the hand at 0.35 (the hand's disc from 0.335).
    W = H = 480
    frame = render.arm_frames_2d(make_clip([(0.0, 0.0)], handle_pos=[[-5.0, -5.0]]), width=W)[0]
    view = render.view_2d(W, H)
    metres_per_pixel = (view[1] - view[0]) / W

    def arm_thickness(x: float) -> float:
        """Height (m) of the arm-coloured run in the column at plane x."""
        col = int(render.world_to_pixel_2d([x, 0.0], view, W, H)[0])
        is_arm = np.abs(frame[:, col].astype(int) - rgb255(render.ARM_RGB)).max(-1) <= 1
        return is_arm.sum() * metres_per_pixel

    # Within two pixels: the anti-aliased rim is not the exact colour.
    tolerance = 2 * metres_per_pixel
    assert arm_thickness(0.22) == pytest.approx(2 * render.FOREARM_RADIUS, abs=tolerance)
    assert arm_thickness(0.32) == pytest.approx(2 * render.WRIST_RADIUS, abs=tolerance)
    assert render.WRIST_RADIUS < render.HAND_RADIUS  # the hand's disc covers the wrist's end


# --- MuJoCo frames ----------------------------------------------------------------------


def mujoco_or_skip(clip, **kwargs):
    try:
        return render.arm_frames_mujoco(clip, **kwargs)
    except render.NoGLContextError as err:
        pytest.skip(f"no OpenGL context on this machine (MUJOCO_GL=egl/osmesa): {err}")


def test_mujoco_frames_follow_the_posture_and_the_handle():
    clip = make_clip(
        [(0.3, 0.9), (1.2, 0.4), (0.3, 0.9), (0.3, 0.9)],
        handle_pos=[[0.08, 0.25]] * 3 + [[0.0, 0.25]],
    )
    frames = mujoco_or_skip(clip, width=160, height=120)
    assert frames.shape == (4, 120, 160, 3) and frames.dtype == np.uint8
    assert frames.std() > 5  # a scene, not a blank buffer
    assert np.array_equal(frames[0], frames[2])  # same posture, same handle
    assert np.abs(frames[0].astype(int) - frames[1]).max() > 50  # the arm moved
    assert np.abs(frames[0].astype(int) - frames[3]).max() > 50  # the handle moved


def test_mujoco_draws_the_wrist(tmp_path):
    # The same posture without the MJCF's wrist geom: only a small region differs.
    text = Path(render.default_model_path()).read_text()
    bare = tmp_path / "arm_without_wrist.xml"
    bare.write_text(re.sub(r'\n\s*<geom name="wrist"[^>]*/>', "", text))
    assert 'name="wrist"' in text and 'name="wrist"' not in bare.read_text()
    clip = make_clip([(0.0, 0.0)])
    with_wrist = mujoco_or_skip(clip, width=240, height=240)[0].astype(int)
    without = mujoco_or_skip(clip, model_path=bare, width=240, height=240)[0].astype(int)
    differs = np.abs(with_wrist - without).max(-1) > 30
    assert 20 < differs.sum() < 0.02 * differs.size, differs.sum()
    rows, cols = np.nonzero(differs)
    assert np.ptp(rows) < 30 and np.ptp(cols) < 30  # one small patch: the wrist


def test_mujoco_places_a_fixed_cup_and_a_mocap_cup(tmp_path):
    text = Path(render.default_model_path()).read_text()
    mocap_xml = tmp_path / "arm_mocap_cup.xml"
    mocap_xml.write_text(
        text.replace('<body name="cup" pos=', '<body name="cup" mocap="true" pos=')
    )
    assert 'name="cup" mocap="true"' in mocap_xml.read_text()
    here, there = (0.04, 0.25), (-0.10, 0.28)
    for model_path in (None, mocap_xml):
        frames = [
            mujoco_or_skip(
                make_clip([(0.3, 0.9)], cup_pos=cup), model_path=model_path, width=160, height=120
            )[0]
            for cup in (here, there)
        ]
        # The cup's blue is where the cup is: its centroid moves left with the cup.
        blue = [np.nonzero(f[..., 2].astype(int) - f[..., 0] > 80)[1].mean() for f in frames]
        assert blue[1] < blue[0] - 10, (model_path, blue)


def test_arm_frames_falls_back_to_2d_without_gl(monkeypatch):
    def no_gl(width, height):
        raise render.NoGLContextError("no OpenGL context for MuJoCo's renderer (egl: test)")

    monkeypatch.setattr(render, "_gl_context", no_gl)
    messages = []
    frames, backend = render.arm_frames(
        make_clip([(0.3, 0.9)]), 100, 80, on_fallback=messages.append
    )
    assert backend == "2d" and frames.shape == (1, 80, 100, 3)
    assert len(messages) == 1 and "\n" not in messages[0] and "2-D" in messages[0]


# --- composition ------------------------------------------------------------------------


def count_rgb(frame: np.ndarray, rgb) -> int:
    return int((np.abs(frame.astype(int) - rgb255(rgb).astype(int)).max(-1) <= 2).sum())


def test_gate_bars_reflect_the_gates():
    actor = [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.0, 0.0]]
    critic = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]
    clip = make_clip([(0.3, 0.9)] * 4, gates=actor, critic=critic)
    arm = np.zeros((4, 120, 100, 3), np.uint8)
    out = render.compose_frames(arm, clip, fps=20)
    assert out.shape[:2] == (4, 120) and out.shape[2] % 2 == 0 and out.shape[2] > 100
    assert np.array_equal(out[:, :, :100], arm)  # the arm frame untouched
    blue, orange = render.expert_colors(2)
    panel = out[:, :, 100:]
    full = count_rgb(panel[0], blue)
    assert full > 200  # a tall bar region of expert 0's colour
    assert count_rgb(panel[0], orange) < full / 50  # expert 1's bar is empty
    assert count_rgb(panel[1], blue) < full / 50 and count_rgb(panel[1], orange) > 0.9 * full
    assert 0.4 * full < count_rgb(panel[2], blue) < 0.6 * full  # half the gate, half the bar
    assert 0.4 * full < count_rgb(panel[2], orange) < 0.6 * full
    # The critic's gate 1.0 for expert 0: a full bar again, in the right half of the panel.
    cols = np.nonzero((np.abs(panel[3].astype(int) - rgb255(blue)).max(-1) <= 2).any(0))[0]
    assert count_rgb(panel[3], blue) > 0.9 * full and cols.min() > panel.shape[2] / 2


def test_outcome_appears_once_its_trial_has_ended():
    trial = np.array([0, 0, 0, 1, 1, 1])
    clip = make_clip([(0.3, 0.9)] * 6, trial=trial, outcome=["handle", "cup"])
    out = render.compose_frames(np.zeros((6, 240, 200, 3), np.uint8), clip, fps=20)
    panel = out[:, :, 200:].astype(int)
    # The outcomes are listed in the right half; the key's red handle disc is in the left.
    outcomes = panel[:, :, panel.shape[2] // 2 :]

    def greenish(frame):  # the dark-green "trial 1: handle"
        return int(
            ((frame[..., 1] - frame[..., 0] > 40) & (frame[..., 1] - frame[..., 2] > 40)).sum()
        )

    def reddish(frame):  # the dark-red "trial 2: cup" (the 2 experts are blue and orange)
        r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
        return int(((r - g > 60) & (r - b > 60) & (g < 90)).sum())

    assert [greenish(f) > 0 for f in outcomes] == [False, False, True, True, True, True]
    assert [reddish(f) > 0 for f in outcomes] == [False] * 5 + [True]
    # Time and trial texts change from step to step; the same state draws the same panel.
    assert not np.array_equal(panel[0], panel[1])


def test_key_names_the_hand_the_handle_and_the_cup():
    clip = make_clip([(0.3, 0.9)] * 3, gates=[[0.0, 0.0]] * 3)
    out = render.compose_frames(np.zeros((3, 480, 480, 3), np.uint8), clip, fps=20)
    panel = out[:, :, 480:]
    assert [name for name, _, _ in render.LEGEND] == ["hand", "handle", "cup"]
    centres, counts, texts = [], [], []
    for _, rgb, _ in render.LEGEND:
        # Disc of the shape's exact colour (the gates are 0, so no bar is drawn).
        (col, row), n = centroid_of(panel[0], rgb, tolerance=2)
        centres.append((col, row))
        counts.append(n)
        # Its label: black text pixels on the disc's row, just to the right of it.
        band = panel[0, int(row) - 3 : int(row) + 4, int(col) + 12 : int(col) + 90]
        dark = np.nonzero((band.max(-1) < 100).any(0))[0]
        texts.append(dark.max() - dark.min() + 1 if dark.size else 0)
    cols, rows = np.array(centres).T
    assert np.ptp(cols) <= 2  # one column of discs...
    assert cols.max() < panel.shape[2] / 3  # ...at the left of the panel...
    assert rows[0] < rows[1] < rows[2] < 0.56 * 480  # ...top to bottom, above the gates
    # Sized as the shapes are: cup (0.025 m) > hand (0.015 m) > handle (0.01 m).
    assert counts[2] > counts[0] > counts[1] > 10
    # A label beside each: "handle" is the widest word, "cup" the narrowest.
    assert texts[1] > texts[0] > texts[2] > 10


def test_compose_is_fast_enough():
    # 50 frames of the 200 a 10-second clip has; the full clip takes about 2 s here.
    import time

    clip = make_clip(
        [(0.3, 0.9)] * 50,
        gates=np.random.default_rng(0).random((50, 4)),
        critic=np.random.default_rng(1).random((50, 4)),
    )
    start = time.perf_counter()
    render.compose_frames(np.zeros((50, 480, 480, 3), np.uint8), clip)
    assert time.perf_counter() - start < 7.5


def test_check_clip_names_the_field():
    good = make_clip([(0.3, 0.9)] * 3)
    assert render.check_clip(good) == 3
    with pytest.raises(ValueError, match="handle_pos"):
        render.check_clip(good._replace(handle_pos=np.zeros((2, 2))))
    with pytest.raises(ValueError, match="critic_gates"):
        render.check_clip(good._replace(critic_gates=np.zeros((3, 3))))
    with pytest.raises(ValueError, match="outcome"):
        render.check_clip(good._replace(outcome=["hit"]))
    with pytest.raises(ValueError, match="trial"):
        render.check_clip(good._replace(trial=np.array([0, 1, 1])))


# --- encoding ---------------------------------------------------------------------------


def test_gif_and_mp4_round_trip(tmp_path):
    import imageio.v2 as imageio2
    import imageio.v3 as iio

    colours = np.array(
        [[200, 30, 30], [30, 200, 30], [30, 30, 200], [220, 220, 40], [40, 40, 40]], np.uint8
    )
    frames = np.broadcast_to(colours[:, None, None, :], (5, 48, 64, 3)).copy()
    gif = render.write_video(frames, tmp_path / "clip.gif", fps=10)
    back = iio.imread(gif, index=None)
    assert back.shape[:3] == (5, 48, 64)
    np.testing.assert_allclose(back[:, 24, 32, :3], colours, atol=3)
    assert iio.immeta(gif)["duration"] == 100  # ms per frame at 10 fps

    mp4 = render.write_video(frames, tmp_path / "clip.mp4", fps=10)
    reader = imageio2.get_reader(mp4, format="FFMPEG")
    try:
        assert reader.count_frames() == 5
        assert reader.get_meta_data()["fps"] == pytest.approx(10)
        first = reader.get_data(0)
    finally:
        reader.close()
    assert first.shape == (48, 64, 3)
    np.testing.assert_allclose(first[24, 32], colours[0], atol=12)

    # Odd sizes are padded to even for yuv420p.
    odd = render.write_video(frames[:, :47, :63], tmp_path / "odd.mp4", fps=10)
    reader = imageio2.get_reader(odd, format="FFMPEG")
    try:
        assert reader.get_data(0).shape == (48, 64, 3)
    finally:
        reader.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.gif", "clip.mp4", "odd.mp4"]


def test_write_video_refuses_before_any_work(tmp_path, monkeypatch):
    def must_not_run(*args):
        raise AssertionError("encoder called")

    monkeypatch.setattr(render, "_ENCODERS", {".mp4": must_not_run, ".gif": must_not_run})
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match=r"'\.avi'"):
        render.write_video(frames, tmp_path / "clip.avi")
    with pytest.raises(FileNotFoundError, match="no such directory") as err:
        render.write_video(frames, tmp_path / "missing" / "clip.mp4")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="uint8"):
        render.write_video(frames.astype(float), tmp_path / "clip.gif")
    assert list(tmp_path.iterdir()) == []


def test_a_failing_encoder_leaves_no_file(tmp_path, tmp_path_factory, monkeypatch):
    import imageio_ffmpeg

    # An "ffmpeg" that reads a little, writes half a video to its output and fails.
    fake = tmp_path_factory.mktemp("bin") / "ffmpeg"
    fake.write_text('#!/bin/sh\nfor out; do :; done\nhead -c 100 > "$out"\nexit 1\n')
    fake.chmod(0o755)
    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", lambda: str(fake))
    frames = np.zeros((6, 8, 8, 3), np.uint8)
    with pytest.raises(RuntimeError, match="ffmpeg exited with status 1"):
        render.write_video(frames, tmp_path / "new.mp4")
    assert list(tmp_path.iterdir()) == []
    # An earlier video at the path stays as it was.
    old = tmp_path / "old.mp4"
    old.write_bytes(b"earlier video")
    with pytest.raises(RuntimeError, match="ffmpeg exited"):
        render.write_video(frames, old)
    assert old.read_bytes() == b"earlier video" and list(tmp_path.iterdir()) == [old]


def test_videos_get_the_mode_of_every_other_results_file(tmp_path):
    from mjx_reach.core.atomic import atomic_write_text

    umask = os.umask(0)
    os.umask(umask)
    atomic_write_text(tmp_path / "table.txt", "a results file\n")
    other = stat.S_IMODE((tmp_path / "table.txt").stat().st_mode)
    assert other == 0o666 & ~umask  # 0o644 under the usual umask 022
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    for name in ("clip.mp4", "clip.gif"):
        video = render.write_video(frames, tmp_path / name, fps=10)
        assert stat.S_IMODE(video.stat().st_mode) == other, name  # not mkstemp's 0o600


FORK_SCRIPT = """
import subprocess, sys, threading
import jax.numpy as jnp
import numpy as np
from mjx_reach.trained import render

jnp.ones(3).block_until_ready()  # JAX's backend is up: its at-fork warning is armed
stop = threading.Event()
worker = threading.Thread(target=stop.wait)  # and another thread runs besides JAX's
worker.start()
render.write_video(np.zeros((4, 16, 16, 3), np.uint8), sys.argv[1], fps=10)
print("--- control ---", file=sys.stderr, flush=True)
subprocess.run(["true"], preexec_fn=lambda: None, check=True)  # a real fork of this process
stop.set()
worker.join()
"""


def test_mp4_encoder_does_not_fork_the_jax_process(tmp_path):
    # The watch command's case: JAX is loaded and multithreaded when the video is encoded.
    # Forking such a process can deadlock the child; JAX warns on every fork.
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", FORK_SCRIPT, str(tmp_path / "clip.mp4")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    encoding, control = out.stderr.split("--- control ---")
    assert "os.fork() was called" in control  # the check can see a fork
    assert "os.fork()" not in encoding, encoding
    assert (tmp_path / "clip.mp4").stat().st_size > 0


# --- figures ----------------------------------------------------------------------------


def test_contact_sheet_rows_are_conditions():
    rng = np.random.default_rng(0)
    rows = {c: rng.integers(0, 255, (4, 30, 40, 3), dtype=np.uint8) for c in ("left", "right")}
    rows["centre"] = rows["left"][:3]
    fig = render.contact_sheet(rows, "seed 3", column_labels=["0", "1", "2", "3"])
    axes = np.array(fig.axes).reshape(3, 4)
    assert [ax.get_ylabel() for ax in axes[:, 0]] == ["left", "right", "centre"]
    assert [len(ax.images) for ax in axes.ravel()] == [1] * 4 + [1] * 4 + [1, 1, 1, 0]
    assert np.array_equal(axes[1, 2].images[0].get_array(), rows["right"][2])
    assert fig.get_suptitle() == "seed 3"
    fig.canvas.draw()


def test_policy_field_arrows_and_colours():
    G, C, E = 4, 2, 3
    s, e = np.meshgrid(np.linspace(-0.3, 1.6, G), np.linspace(0, 2.4, G), indexing="ij")
    postures = np.stack([s, e], -1)
    eps = postures[None] + np.array([[0.1, -0.2], [-0.3, 0.05]])[:, None, None, :]
    top = np.arange(C * G * G).reshape(C, G, G) % E
    fig = render.policy_field_figure(
        postures, eps, top, ["left", "right"], E, "field", handle_postures=[[0.5, 1.0], [1.0, 0.5]]
    )
    fig.canvas.draw()
    panels = [ax for ax in fig.axes if ax.get_title() in ("left", "right")]
    assert len(panels) == 2
    for c, ax in enumerate(panels):
        (quiver,) = ax.collections[:1]
        np.testing.assert_allclose(quiver.U, eps[c, ..., 0].ravel() - s.ravel())
        np.testing.assert_allclose(quiver.V, eps[c, ..., 1].ravel() - e.ravel())
        assert np.array_equal(quiver.get_array(), top[c].ravel())
        np.testing.assert_allclose(
            quiver.get_facecolor()[:, :3], np.array(render.expert_colors(E))[top[c].ravel()]
        )
        (star,) = ax.lines
        np.testing.assert_allclose(np.ravel(star.get_data()), [[0.5, 1.0], [1.0, 0.5]][c])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["expert 0", "expert 1", "expert 2", "handle posture"]
    with pytest.raises(ValueError, match="top_expert"):
        render.policy_field_figure(postures, eps, top + 1, ["left", "right"], E)


def test_render_imports_neither_jax_nor_mujoco():
    code = (
        "import sys, mjx_reach.trained.render; print('jax' in sys.modules, 'mujoco' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


GL_SCRIPT = """
import sys
import numpy as np
if sys.argv[1] == "mujoco-first":
    import mujoco  # picks mujoco.Renderer's backend now, GLFW with MUJOCO_GL unset
from mjx_reach.trained import render
clip = render.Clip(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2), np.ones((2, 1)),
                   np.ones((2, 1)), np.arange(2) * 0.05, np.zeros(2, int), ["cup"])
try:
    frames = render.arm_frames_mujoco(clip, width=32, height=24)
    print("ok", frames.shape)
except render.NoGLContextError as err:
    print("NoGL", err)
"""


def run_gl_script(*args, **env_changes):
    import os

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env.update(env_changes)
    out = subprocess.run(
        [sys.executable, "-c", GL_SCRIPT, *args], capture_output=True, text=True, env=env
    )
    assert out.returncode == 0 and out.stderr == "", out.stderr
    return out.stdout.strip()


def test_mujoco_renders_when_mujoco_was_imported_first():
    # The CLI's case: mjx_reach.world.env imports mujoco (which then picks GLFW for
    # mujoco.Renderer) before anything imports render; render makes its own EGL context.
    out = run_gl_script("mujoco-first")
    if out.startswith("NoGL"):
        pytest.skip(f"no OpenGL context on this machine: {out}")
    assert out == "ok (2, 24, 32, 3)"


def test_no_gl_context_is_one_line_naming_each_backend():
    # libglvnd finds no EGL vendor: EGL fails, then OSMesa is tried (absent here).
    out = run_gl_script("render-first", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent.json")
    assert "\n" not in out
    if out.startswith("ok"):
        pytest.skip("EGL without libglvnd, or OSMesa present: a context was made")
    assert out.startswith("NoGL no OpenGL context") and "egl:" in out and "osmesa:" in out
