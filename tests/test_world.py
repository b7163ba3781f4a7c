"""The MJX world: muscles, determinism, resets, rewards, contact modes, conditions."""

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_reach.world.env import CONDITIONS, World, WorldConfig, WorldParams, default_model_path

PARAMS = WorldParams()


def _rollout(world, state, eps):
    step = world.jitted.step
    qs, out = [], []
    for ep in eps:
        state, r, term, trunc = step(PARAMS, state, jnp.asarray(ep, jnp.float32))
        qs.append(np.asarray(state.qpos))
        out.append((float(r), bool(term), bool(trunc)))
    return state, np.array(qs), out


def test_mjcf_is_radian_planar_and_has_the_named_parts(world):
    m = world.mj_model
    assert np.allclose(world.joint_low, [-0.3, 0.0]) and np.allclose(world.joint_high, [1.6, 2.4])
    assert np.allclose(m.jnt_axis[:2], [[0, 0, 1], [0, 0, 1]])
    assert np.allclose(m.opt.gravity, 0)
    assert m.nu == 2 and np.allclose(m.actuator_ctrlrange, m.jnt_range[:2])
    assert world.link_lengths == pytest.approx((0.15, 0.2))
    assert world.eye_pos[2] > 0.2 and np.allclose(world.eye_pos[:2], 0.0)  # above the shoulder
    left, centre, right = world.handle_poses
    cup = world.cup_pos
    assert left[0] < cup[0] < right[0] and centre[1] < cup[1]  # centre faces the robot


@pytest.mark.parametrize(
    "start,target",
    [
        ((0.0, 0.3), (1.3, 2.1)),
        ((1.4, 2.0), (-0.1, 0.4)),
        ((0.6, 1.2), (1.2, 0.5)),
        ((-0.1, 2.1), (1.4, 0.3)),
    ],
)
def test_muscles_settle_within_one_degree_in_under_a_second(world, start, target):
    state = world.reset_to(PARAMS, jnp.asarray(start, jnp.float32), 0)
    _, qs, _ = _rollout(world, state, [target] * 30)  # 1.5 s
    error = np.abs(qs - np.asarray(target)).max(axis=1)
    settled = np.flatnonzero(error > np.deg2rad(1.0))
    settle_time = (settled[-1] + 1) * world.config.control_period if settled.size else 0.0
    assert settle_time < 1.0, settle_time
    assert settle_time > 0.1  # it is a real movement, not a teleport
    assert np.all(qs >= world.joint_low - 1e-6) and np.all(qs <= world.joint_high + 1e-6)


def test_same_key_same_actions_bitwise_identical(world):
    eps = np.random.default_rng(0).uniform(world.joint_low, world.joint_high, (40, 2))

    def run(seed):
        state = world.jitted.reset(PARAMS, jax.random.key(seed), jnp.int32(1))
        _, qs, out = _rollout(world, state, eps)
        return qs, out

    (qa, oa), (qb, ob), (qc, _) = run(7), run(7), run(8)
    assert np.array_equal(qa, qb) and oa == ob
    assert not np.array_equal(qa, qc)


def test_resets_are_random_and_never_touch(world):
    keys = jax.random.split(jax.random.key(0), 2000)
    conditions = jnp.arange(2000, dtype=jnp.int32) % 3
    states = jax.jit(jax.vmap(world.reset, in_axes=(None, 0, 0)))(PARAMS, keys, conditions)
    q = np.asarray(states.qpos)
    assert len(np.unique(q, axis=0)) == 2000
    span = world.joint_high - world.joint_low
    # uniform over the ranges: quartiles near 1/4, 1/2, 3/4 of each range
    quartiles = (np.quantile(q, [0.25, 0.5, 0.75], axis=0) - world.joint_low) / span
    assert np.allclose(quartiles, [[0.25] * 2, [0.5] * 2, [0.75] * 2], atol=0.05)
    gaps = jax.jit(jax.vmap(world.touch_gaps))(states.qpos, conditions)
    assert np.all(np.asarray(gaps[0]) > 0) and np.all(np.asarray(gaps[1]) > 0)
    assert np.all(np.asarray(states.qvel) == 0)


def test_test_grid_is_regular_and_starts_clear_of_the_cup(world):
    grid = world.test_grid()
    assert grid.shape == (3, 64, 2)
    touch_gaps = jax.jit(jax.vmap(world.touch_gaps, in_axes=(0, None)))  # one program
    for c in range(3):
        gaps = touch_gaps(jnp.asarray(grid[c], jnp.float32), jnp.int32(c))
        assert np.all(np.asarray(gaps[0]) >= world.config.grid_clearance - 1e-6)
        assert np.all(np.asarray(gaps[1]) >= world.config.grid_clearance - 1e-6)
        moved = world.grid_moved[c]
        assert moved.sum() <= 6  # only the vertices inside the touch zone move ...
        regular = grid[c][~moved]
        # ... and the others are exactly the 8 x 8 vertices over the joint ranges
        s = np.linspace(world.joint_low[0], world.joint_high[0], 8)
        e = np.linspace(world.joint_low[1], world.joint_high[1], 8)
        full = np.stack(np.meshgrid(s, e, indexing="ij"), -1).reshape(-1, 2)
        assert np.allclose(regular, full[~moved])
        assert np.allclose(grid[c][moved, 0], full[moved, 0])  # moved along the elbow only


def _touching_posture(world, condition, on="handle"):
    handle = world.handle_poses[condition][:2]
    cup = world.cup_pos[:2]
    if on == "handle":  # just past contact, on the side away from the cup
        out = (handle - cup) / np.linalg.norm(handle - cup)
        hand = handle + out * (world.hand_radius + world.handle_radius - 0.002)
    else:  # the far side of the cup body, away from every handle
        hand = cup + np.array([0.0, 1.0]) * (world.hand_radius + world.cup_radius - 0.002)
    return world.posture_for_hand(hand)


@pytest.mark.parametrize("condition", range(3))
def test_reward_cases(world, condition):
    # hand on the handle: +1, terminated
    q = _touching_posture(world, condition, "handle")
    state = world.reset_to(PARAMS, jnp.asarray(q, jnp.float32), condition)
    _, _, out = _rollout(world, state, [q])
    assert out == [(1.0, True, False)]
    # hand on the cup body: -0.2, terminated
    q = _touching_posture(world, condition, "cup")
    state = world.reset_to(PARAMS, jnp.asarray(q, jnp.float32), condition)
    _, _, out = _rollout(world, state, [q])
    assert out[0][0] == pytest.approx(-0.2) and out[0][1:] == (True, False)
    # elsewhere: 0 until the time-out truncates the trial after exactly 4 s
    q = np.array([0.0, 0.3])
    state = world.reset_to(PARAMS, jnp.asarray(q, jnp.float32), condition)
    _, _, out = _rollout(world, state, [q] * 80)
    assert all(o == (0.0, False, False) for o in out[:79])
    assert out[79] == (0.0, False, True)


def test_a_moving_hand_touches_in_the_middle_of_a_period(world):
    """A fast sweep across the right handle: the hand is clear of the handle at both ends
    of the period in which it touches it (only a substep's check sees the touch), and at
    the period's end it is on the cup: the first touch of the period, the handle, decides
    the reward (+1, not -0.2)."""
    c = 2
    target = _touching_posture(world, c, "handle")
    start = target + np.array([-0.35, 0.0])
    state = world.reset_to(PARAMS, jnp.asarray(start, jnp.float32), c)
    _, qs, out = _rollout(world, state, [target + np.array([0.6, 0.0])] * 10)
    k = next(i for i, o in enumerate(out) if o[1])
    assert out[k] == (1.0, True, False)
    before = start if k == 0 else qs[k - 1]
    gap_handle_before, _ = world.planar_touch_gaps(jnp.asarray(before, jnp.float32), c)
    gap_handle_after, gap_cup_after = world.planar_touch_gaps(jnp.asarray(qs[k], jnp.float32), c)
    assert float(gap_handle_before) > 0 and float(gap_handle_after) > 0
    assert float(gap_cup_after) < 0


@pytest.mark.slow  # builds and compiles the MJX-contact world
def test_geometric_and_mjx_touch_detection_agree(world):
    """300 rollouts aimed at the cup region: both modes see the same touch events."""
    mjx_world = World(WorldConfig(contact_mode="mjx"))
    rng = np.random.default_rng(0)
    n, steps = 300, 20
    aims = np.stack([world.posture_for_hand(world.handle_poses[c][:2]) for c in range(3)])
    conditions = rng.integers(0, 3, n)
    eps = aims[conditions][:, None, :] + rng.normal(0, 0.25, (n, steps, 2))
    keys = jax.random.split(jax.random.key(1), n)

    def rollouts(w):
        def one(key, condition, ep_seq):
            state = w.reset(PARAMS, key, condition)

            def body(state, ep):
                state, r, term, trunc = w.step(PARAMS, state, ep)
                return state, (r, term)

            return jax.lax.scan(body, state, ep_seq)[1]

        return jax.jit(jax.vmap(one))(keys, jnp.asarray(conditions), jnp.asarray(eps, jnp.float32))

    r_geo, t_geo = rollouts(world)
    r_mjx, t_mjx = rollouts(mjx_world)
    first = lambda t: np.where(np.asarray(t).any(1), np.asarray(t).argmax(1), -1)  # noqa: E731
    assert np.asarray(t_geo).any(1).sum() > 100  # most rollouts really touch something
    assert np.array_equal(first(t_geo), first(t_mjx))
    idx = np.flatnonzero(first(t_geo) >= 0)
    steps_ = first(t_geo)[idx]
    assert np.array_equal(np.asarray(r_geo)[idx, steps_], np.asarray(r_mjx)[idx, steps_])
    assert len(set(np.asarray(r_geo)[idx, steps_].tolist())) == 2  # handle and cup touches


def test_conditions_differ_only_in_the_handle_pose(world):
    q = jnp.asarray([0.3, 1.1], jnp.float32)
    states = [world.reset_to(PARAMS, q, c) for c in range(3)]
    for s in states[1:]:
        assert np.array_equal(s.qpos, states[0].qpos) and np.array_equal(
            s.hand_pos, states[0].hand_pos
        )
        assert not np.array_equal(s.handle_pos, states[0].handle_pos)
        assert not np.array_equal(s.gaze, states[0].gaze)
    stepped = [world.jitted.step(PARAMS, s, jnp.asarray([1.0, 0.5]))[0] for s in states]
    assert all(np.array_equal(s.qpos, stepped[0].qpos) for s in stepped)
    data = [world._data(q, jnp.zeros(2), q, s.handle_pos) for s in states]
    for d in data[1:]:
        diff = [
            name
            for name in ("qpos", "qvel", "ctrl", "mocap_pos", "mocap_quat", "xfrc_applied")
            if not np.array_equal(getattr(d, name), getattr(data[0], name))
        ]
        assert diff == ["mocap_pos"]


def test_jit_vmap_step_over_keys_and_conditions(world):
    keys = jax.random.split(jax.random.key(2), 64)
    conditions = jnp.arange(3, dtype=jnp.int32)
    reset = jax.vmap(jax.vmap(world.reset, in_axes=(None, 0, None)), in_axes=(None, None, 0))
    states = jax.jit(reset)(PARAMS, keys, conditions)
    assert states.qpos.shape == (3, 64, 2)
    step = jax.jit(jax.vmap(jax.vmap(world.step, in_axes=(None, 0, 0)), in_axes=(None, 0, 0)))
    eps = jnp.broadcast_to(jnp.asarray([0.8, 1.2]), (3, 64, 2))
    states, r, term, trunc = step(PARAMS, states, eps)
    assert r.shape == term.shape == trunc.shape == (3, 64)
    assert np.all(np.isfinite(np.asarray(states.qpos)))
    assert set(np.unique(np.asarray(r)).tolist()) <= {1.0, -0.2, 0.0} | {np.float32(-0.2).item()}
    assert np.all(np.asarray(states.condition) == np.arange(3)[:, None])


def test_gaze_reflex_fixates_the_handle(world):
    for c in range(3):
        s = world.reset_to(PARAMS, jnp.asarray([0.3, 1.0], jnp.float32), c)
        pan, tilt = np.asarray(s.gaze)
        d = world.handle_poses[c] - world.eye_pos
        horizontal = np.hypot(d[0], d[1])
        direction = np.array([np.sin(pan) * np.cos(tilt), np.cos(pan) * np.cos(tilt), np.sin(tilt)])
        assert np.allclose(direction, d / np.linalg.norm(d), atol=1e-6)
        assert tilt < 0 and horizontal > 0  # looking down at the plane
    assert len(CONDITIONS) == 3


def test_planar_kinematics_equal_the_mjx_kinematics(world):
    q = jax.random.uniform(
        jax.random.key(3), (500, 2), jnp.float32, world.joint_low, world.joint_high
    )
    mjx_hand = jax.jit(jax.vmap(world.hand_position))(q)
    assert np.allclose(jax.jit(world.planar_hand_position)(q), mjx_hand, atol=1e-6)
    # jitted, the condition traced: op by op they compiled some 170 small programs
    touch_gaps = jax.jit(jax.vmap(world.touch_gaps, in_axes=(0, None)))
    planar_touch_gaps = jax.jit(world.planar_touch_gaps)
    for c in range(3):
        a = touch_gaps(q, jnp.int32(c))
        b = planar_touch_gaps(q, jnp.int32(c))
        assert np.allclose(a[0], b[0], atol=1e-6) and np.allclose(a[1], b[1], atol=1e-6)


def test_untrained_hand_position_is_worked_out_by_hand_and_sits_at_the_cup(world):
    # Joint-range middle (0.65, 1.2) rad: x = 0.15 cos 0.65 + 0.2 cos 1.85
    # = 0.11941 - 0.05512 = 0.06429, y = 0.15 sin 0.65 + 0.2 sin 1.85 = 0.09078 + 0.19226
    # = 0.28304; 0.04101 m from the cup centre at (0.04, 0.25), i.e. 1.0 mm outside the
    # 0.040 m touch distance (docs/world.md).
    hand = world.untrained_hand_position
    assert hand == pytest.approx([0.06429, 0.28304], abs=2e-5)
    mjx_hand = np.asarray(jax.jit(world.hand_position)(jnp.asarray([0.65, 1.2], jnp.float32)))
    assert np.allclose(hand, mjx_hand, atol=1e-6)
    gap_cup = np.linalg.norm(hand - world.cup_pos[:2]) - world.hand_radius - world.cup_radius
    assert gap_cup == pytest.approx(0.0010, abs=1e-4)


# --- the wrist: a geom drawn only ---------------------------------------------------------


def _mjcf_without_wrist(tmp_path) -> Path:
    text = Path(default_model_path()).read_text()
    stripped, n = re.subn(r'\n\s*<geom name="wrist"[^>]*/>', "", text)
    assert n == 1
    path = tmp_path / "arm_without_wrist.xml"
    path.write_text(stripped)
    return path


def _rollout_native(model: mujoco.MjModel, steps: int = 600):
    """qpos, qvel, qacc and actuator forces [steps, 8] and contact counts [steps] of native
    MuJoCo, contacts on (the MJCF's pairs), under random equilibrium points."""
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    trace, ncon = [], []
    for t in range(steps):
        if t % 50 == 0:
            low, high = model.actuator_ctrlrange.T
            data.ctrl[:] = rng.uniform(low, high)
        mujoco.mj_step(model, data)
        trace.append(np.concatenate([data.qpos, data.qvel, data.qacc, data.actuator_force]))
        ncon.append(data.ncon)
    return np.array(trace), np.array(ncon)


def test_the_wrist_is_drawn_only_and_changes_no_dynamics(tmp_path):
    """The wrist bridges the forearm's capsule (0.14 m) and the hand (0.20 m) in pictures:
    no mass, no contact, so the compiled model and its rollouts are bit for bit those of
    the MJCF without it."""
    wrist_xml = ET.parse(default_model_path()).find(".//geom[@name='wrist']")
    assert wrist_xml.get("mass") == "0" and wrist_xml.get("density") is None
    model = mujoco.MjModel.from_xml_path(default_model_path())
    bare = mujoco.MjModel.from_xml_path(str(_mjcf_without_wrist(tmp_path)))
    geom = mujoco.mjtObj.mjOBJ_GEOM
    wrist = mujoco.mj_name2id(model, geom, "wrist")
    forearm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "forearm")
    assert model.ngeom == bare.ngeom + 1 and model.geom_bodyid[wrist] == forearm
    assert model.geom_contype[wrist] == 0 and model.geom_conaffinity[wrist] == 0
    assert wrist not in {*model.pair_geom1, *model.pair_geom2}
    assert model.geom_group[wrist] == 2  # visual
    # It reaches from the forearm's capsule into the hand, and is thinner than the hand.
    hand = mujoco.mj_name2id(model, geom, "hand")
    fromto = model.geom_pos[wrist][0] + np.array([-1, 1]) * model.geom_size[wrist][1]
    assert fromto == pytest.approx([0.14, 0.20])
    assert model.geom_size[wrist][0] < model.geom_size[hand][0]
    # Everything the dynamics read is bitwise as without the wrist...
    prefixes = ("body_", "jnt_", "dof_", "actuator_", "pair_margin", "pair_gap")
    # (body_geomadr and body_geomnum count geoms: the forearm has one more, those after shift)
    counts = {"body_geomadr", "body_geomnum"}
    fields = [f for f in dir(bare) if f.startswith(prefixes) and f not in counts]
    assert {"body_mass", "body_inertia", "body_ipos", "body_iquat"} <= set(fields)
    for field in fields:
        a, b = np.asarray(getattr(model, field)), np.asarray(getattr(bare, field))
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
    # ...and so are the other geoms (found by name) and the contact pairs.
    for i in range(bare.ngeom):
        name = mujoco.mj_id2name(bare, geom, i)
        j = mujoco.mj_name2id(model, geom, name)
        assert np.array_equal(model.geom_size[j], bare.geom_size[i]), name
        assert np.array_equal(model.geom_pos[j], bare.geom_pos[i]), name
    pairs = [
        {mujoco.mj_id2name(m, geom, int(g)) for g in (m.pair_geom1[k], m.pair_geom2[k])}
        for m in (model, bare)
        for k in range(m.npair)
    ]
    assert pairs[: model.npair] == pairs[model.npair :]
    # A native rollout with contacts on: the same bits, the same contacts (some).
    (trace, ncon), (trace_bare, ncon_bare) = _rollout_native(model), _rollout_native(bare)
    assert trace.tobytes() == trace_bare.tobytes()
    assert np.array_equal(ncon, ncon_bare) and ncon.max() > 0
    # MJX's contact buffer has the same two pair slots.
    from mujoco import mjx

    slots = [mjx.make_data(mjx.put_model(m))._impl.contact.dist.shape for m in (model, bare)]
    assert slots[0] == slots[1] == (2,)


@pytest.mark.slow  # builds and compiles two MJX-contact worlds
def test_the_wrist_changes_no_mjx_rollout(tmp_path):
    bare = str(_mjcf_without_wrist(tmp_path))
    for mode in ("mjx", "geometric"):
        runs = []
        for path in (None, bare):
            w = World(WorldConfig(model_path=path, contact_mode=mode))
            state = w.reset_to(PARAMS, jnp.asarray([0.3, 0.9], jnp.float32), 1)
            aim = w.posture_for_hand(w.handle_poses[1][:2])  # into the centre handle
            _, qs, out = _rollout(w, state, [*np.linspace([0.3, 0.9], aim, 10), *[aim] * 10])
            runs.append((qs, out))
        assert runs[0][0].tobytes() == runs[1][0].tobytes() and runs[0][1] == runs[1][1], mode
        assert any(term for _, term, _ in runs[0][1]), mode  # the hand did touch
