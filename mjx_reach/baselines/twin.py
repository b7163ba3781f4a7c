"""A plain NumPy (float64) twin of the model, driven by native MuJoCo, one replicate at a
time: the check of the JAX implementation and the speed baseline of ``mjx-reach bench``.

Written the way a researcher without JAX would write it: one class for the agent, one for
the world, one loop. It follows docs/model.md sections 2-7 line by line and shares no code with
the JAX package except the MJCF, the world's fixed geometry (handle poses, map ranges:
:class:`~mjx_reach.baselines.geometry.BaselineGeometry`, read from the MJCF with MuJoCo
alone) and the default parameter values.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from mjx_reach.agent import gating, noise
from mjx_reach.agent.model import AgentParams
from mjx_reach.baselines.geometry import BaselineGeometry, as_geometry
from mjx_reach.world.env import CUP_REWARD, HANDLE_REWARD, WorldConfig
from mjx_reach.world.perception import PerceptionConfig, PerceptionParams


# --------------------------------------------------------------------------- perception
def gaussian_map(values, ranges):
    """21 x 21 population code of a 2-vector, flattened (441,)."""
    units = np.arange(21)
    code = []
    for value, (low, high) in zip(values, ranges, strict=True):
        position = (value - low) / (high - low) * 20
        code.append(np.exp(-0.5 * (units - position) ** 2))
    return np.outer(code[0], code[1]).ravel()


def arm_code(qpos, hand, target, joint_range, scale, width):
    """Arm-posture map (2205,): the posture code times the five displacement gains."""
    posture = gaussian_map(qpos, joint_range)
    preferred = np.array([[scale, 0], [0, scale], [-scale, 0], [0, -scale], [0, 0]])
    d = np.asarray(target) - np.asarray(hand)
    gains = np.exp(-np.sum((d - preferred) ** 2, axis=1) / (2 * width**2))
    return np.concatenate([g * posture for g in gains])


# --------------------------------------------------------------------------- the agent
def rank_gates(potentials, b):
    """Eq. 1: the best expert gets b^0, the next b^-1, ...; ties go to the lower index."""
    order = sorted(range(len(potentials)), key=lambda e: (-potentials[e], e))
    rank = np.empty(len(potentials))
    for k, e in enumerate(order):
        rank[e] = k
    g = b ** (-rank)
    return g / g.sum()


def normalised_noise(buffer, reading, sigma):
    """``N^o`` of eq. 14 under each reading (``noise.LITERAL``, ``CALIBRATED``, ``UNIT``)."""
    norm = np.linalg.norm(buffer)
    if reading == noise.UNIT:
        return buffer / norm if norm > 0 else np.zeros(2)
    if reading == noise.CALIBRATED:  # the buffer on the scale of its stationary rms length rho
        rho = np.sqrt(2 * sigma / (3 * (2 - sigma)))
        buffer, norm = buffer / rho, norm / rho
    return buffer / norm if norm > 1 else buffer


def softmax(z):
    z = z - np.max(z)
    return np.exp(z) / np.sum(np.exp(z))


@dataclass
class NumpyAgent:
    """The mixture-of-experts actor-critic of docs/model.md sections 3-6, float64."""

    n_experts: int
    params: AgentParams = field(default_factory=AgentParams)
    n_inputs: int = 2205
    n_gaze: int = 441

    def __post_init__(self):
        e, n, g = self.n_experts, self.n_inputs, self.n_gaze
        self.actor_w = np.zeros((e, 2, n))
        self.critic_w = np.zeros((e, n))
        self.actor_gate_w = np.zeros((e, g))
        self.critic_gate_w = np.zeros((e, g))
        self.actor_trace = np.zeros((e, 2, n))
        self.critic_trace = np.zeros((e, n))
        self.noise_buffer = np.zeros(2)
        self.has_previous = False
        self.prev_gaze = np.zeros(g)
        self.prev_actor_gates = np.zeros(e)
        self.prev_actor_resp = np.zeros(e)
        self.prev_critic_gates = np.zeros(e)
        self.prev_value = 0.0
        self.prev_expert_values = np.zeros(e)

    def gates(self, weights, gaze):
        p = self.params
        potentials = weights @ gaze
        if int(p.gating_kind) == gating.SOFTMAX:
            return softmax(potentials / p.softmax_temperature)
        if int(p.gating_kind) != gating.RANK:
            raise ValueError("the float64 twin implements rank and softmax gating only")
        return rank_gates(potentials, p.rank_base)

    def critic(self, x, gaze):
        gates = self.gates(self.critic_gate_w, gaze)
        expert_values = self.critic_w @ x
        return gates, expert_values, float(gates @ expert_values)

    def step(self, x, gaze, reward, trial_ended, posture, uniform_draw, ability):
        """One control step in the order of docs/model.md section 5; returns the executed
        action in [0, 1]^2 and a dict of what it computed."""
        p = self.params
        gamma_lambda = p.gamma * p.lam
        td, expert_td = 0.0, np.zeros(self.n_experts)

        critic_gates, expert_values, value = self.critic(x, gaze)
        if self.has_previous:
            if trial_ended:
                td = reward - self.prev_value
                expert_td = reward - self.prev_expert_values
            else:
                td = reward + p.gamma * value - self.prev_value
                expert_td = reward + p.gamma * expert_values - self.prev_expert_values
            # eqs. 11 and 13
            self.actor_w += p.eta_actor_expert * td * self.actor_trace
            self.critic_w += p.eta_critic_expert * expert_td[:, None] * self.critic_trace
            # eq. 9 (posterior of the critic) then eqs. 10 and 12
            c = np.exp(-0.5 * expert_td**2)
            critic_resp = c * self.prev_critic_gates
            if critic_resp.sum() > 0:
                critic_resp = critic_resp / critic_resp.sum()
            else:  # every c underflowed: use logs
                critic_resp = softmax(np.log(self.prev_critic_gates) - 0.5 * expert_td**2)
            # p.actor_gate_critic_mix: an option, not the paper (0 = eq. 10 as written)
            m = p.actor_gate_critic_mix
            actor_target = (1.0 - m) * self.prev_actor_resp + m * critic_resp
            self.actor_gate_w += p.eta_actor_gate * np.outer(
                actor_target - self.prev_actor_gates, self.prev_gaze
            )
            self.critic_gate_w += p.eta_critic_gate * np.outer(
                critic_resp - self.prev_critic_gates, self.prev_gaze
            )

        if trial_ended or not self.has_previous:  # a new trial starts here
            self.actor_trace[:] = 0.0
            self.critic_trace[:] = 0.0
            self.noise_buffer[:] = 0.0
            critic_gates, expert_values, value = self.critic(x, gaze)
            critic_resp = critic_gates

        # actor forward (eq. 2) and exploration noise (eq. 14)
        actor_gates = self.gates(self.actor_gate_w, gaze)
        expert_actions = 1.0 / (1.0 + np.exp(-(self.actor_w @ x)))  # (E, 2)
        action = actor_gates @ expert_actions
        self.noise_buffer = (1 - p.noise_sigma) * self.noise_buffer + p.noise_sigma * np.asarray(
            uniform_draw
        )
        noise_units = p.noise_max * normalised_noise(
            self.noise_buffer, int(p.noise_reading), p.noise_sigma
        )
        ep_relative = 20 * (action - posture)
        ep_noisy = ability * ep_relative + (1 - ability) * noise_units
        executed = np.clip(ep_noisy + 20 * posture, 0, 20) / 20

        # eqs. 6-7
        distance_sq = np.sum((executed - expert_actions) ** 2, axis=1)
        log_c = -0.5 * (p.actor_distance_scale**2) * distance_sq
        actor_resp = softmax(np.log(actor_gates) + log_c)

        # replacing traces
        for e in range(self.n_experts):
            for j in range(2):
                a = expert_actions[e, j]
                fresh = actor_resp[e] * (executed[j] - a) * a * (1 - a) * x
                old = gamma_lambda * self.actor_trace[e, j]
                self.actor_trace[e, j] = np.where(np.abs(old) < np.abs(fresh), fresh, old)
            self.critic_trace[e] = np.maximum(
                gamma_lambda * self.critic_trace[e], critic_resp[e] * x
            )

        self.prev_gaze = gaze.copy()
        self.prev_actor_gates = actor_gates
        self.prev_actor_resp = actor_resp
        self.prev_critic_gates = critic_gates
        self.prev_value = value
        self.prev_expert_values = expert_values
        self.has_previous = True
        info = dict(
            td=td,
            expert_td=expert_td,
            actor_gates=actor_gates,
            critic_gates=critic_gates,
            actor_responsibility=actor_resp,
            critic_responsibility=critic_resp,
            value=value,
        )
        return executed, info


# --------------------------------------------------------------------------- the world
class NativeWorld:
    """The same MJCF in native MuJoCo (float64), stepped from Python."""

    def __init__(self, config: WorldConfig | None = None, geometry=None):
        self.config = config or WorldConfig()
        geometry = as_geometry(geometry or BaselineGeometry.native(self.config))
        self.geometry = geometry
        self.model = mujoco.MjModel.from_xml_path(geometry.model_path)
        self.model.opt.timestep = self.config.control_period / self.config.substeps
        self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.data = mujoco.MjData(self.model)
        self.hand = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "hand")
        handle = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "handle")
        self.handle_mocap = int(self.model.body_mocapid[handle])
        self.handle_z = float(self.model.body_pos[handle][2])
        self.low, self.high = geometry.joint_low, geometry.joint_high
        self.condition = 0
        self.trial_time = 0.0

    def handle_xy(self):
        return self.geometry.handle_xy[self.condition]

    def hand_xy(self):
        return self.data.geom_xpos[self.hand, :2].copy()

    def reset_to(self, qpos, condition):
        mujoco.mj_resetData(self.model, self.data)
        self.condition = int(condition)
        self.data.mocap_pos[self.handle_mocap] = [
            *self.geometry.handle_xy[condition],
            self.handle_z,
        ]
        self.data.qpos[:] = qpos
        self.data.ctrl[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        self.trial_time = 0.0

    def touch(self):
        g = self.geometry
        hand = self.hand_xy()
        if np.linalg.norm(hand - self.handle_xy()) < g.handle_reach:
            return HANDLE_REWARD
        if np.linalg.norm(hand - g.cup_xy) < g.cup_reach:
            return CUP_REWARD
        return None

    def random_reset(self, rng, condition):
        while True:
            q = rng.uniform(self.low, self.high)
            self.reset_to(q, condition)
            if self.touch() is None:
                return

    def step(self, equilibrium_point, trial_timeout=4.0):
        """One control period; returns (reward, terminated, truncated)."""
        self.data.ctrl[:] = np.clip(equilibrium_point, self.low, self.high)
        result = None
        for _ in range(self.config.substeps):
            mujoco.mj_step(self.model, self.data)  # kinematics of the pre-step posture
            if result is None:
                result = self.touch()
        mujoco.mj_kinematics(self.model, self.data)
        if result is None:
            result = self.touch()
        self.trial_time += self.config.control_period
        terminated = result is not None
        steps = round(self.trial_time / self.config.control_period)
        truncated = (not terminated) and steps >= round(trial_timeout / self.config.control_period)
        return (result or 0.0), terminated, truncated


def train_reference(
    n_experts: int = 4,
    conditions=(2,),
    train_seconds: float = 100.0,
    seed: int = 0,
    params: AgentParams | None = None,
    perception_params: PerceptionParams | None = None,
    init_gate_weights: tuple[np.ndarray, np.ndarray] | None = None,
):
    """Train one replicate with the NumPy agent in native MuJoCo.

    Returns ``(agent, stats)`` with handle/cup touches, trials and steps per second.
    """
    params = params or AgentParams()
    perception_params = perception_params or PerceptionParams()
    rng = np.random.default_rng(seed)
    world = NativeWorld()
    perception = PerceptionConfig(world.geometry.joint_range, world.geometry.gaze_range)
    agent = NumpyAgent(n_experts, params)
    if init_gate_weights is None:
        s = params.init_gate_scale
        agent.actor_gate_w = rng.uniform(-s, s, agent.actor_gate_w.shape)
        agent.critic_gate_w = rng.uniform(-s, s, agent.critic_gate_w.shape)
    else:
        agent.actor_gate_w, agent.critic_gate_w = (w.copy() for w in init_gate_weights)
    total = int(round(train_seconds / world.config.control_period))
    span = world.high - world.low
    stats = dict(handle_touches=0, cup_touches=0, trials=0, steps=total)
    reward, ended = 0.0, True
    start = time.perf_counter()
    for t in range(total):
        if ended:
            world.random_reset(rng, rng.choice(conditions))
        gaze_angles = world.geometry.handle_gaze[world.condition]
        x = arm_code(
            world.data.qpos,
            world.hand_xy(),
            world.handle_xy(),
            perception.joint_range,
            perception_params.displacement_scale,
            perception_params.displacement_width,
        )
        xg = gaussian_map(gaze_angles, perception.gaze_range)
        ability = params.ability_start + (params.ability_end - params.ability_start) * t / max(
            total - 1, 1
        )
        posture = (world.data.qpos - world.low) / span
        executed, _ = agent.step(x, xg, reward, ended, posture, rng.uniform(-1, 1, 2), ability)
        reward, terminated, truncated = world.step(world.low + executed * span)
        ended = terminated or truncated
        if terminated:
            stats["handle_touches" if reward > 0 else "cup_touches"] += 1
        stats["trials"] += int(ended)
    stats["steps_per_second"] = total / (time.perf_counter() - start)
    return agent, stats
