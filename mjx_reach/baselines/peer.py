"""The CPU peer of the package: the same model, batched over replicates in NumPy float32,
the arm stepped natively by MuJoCo for the whole batch, one worker process per core.

What it is. ``mjx_reach.baselines.twin`` is the check of the JAX code: one replicate, float64,
written for clarity. It is not what a good engineer without JAX would run to train many
replicates, so it is not a fair baseline for the package's throughput. This module is: it
computes exactly the model of the twin (docs/model.md sections 2-6, the update order of
section 5, every option of ``AgentParams``: rank and softmax gating, the three readings of
eq. 14, ``actor_gate_critic_mix``, ``actor_distance_scale``), but

- batched over B replicates like the package (weights ``[B, E, 2, N]``, traces alike; one
  batched matmul per forward pass, in-place ufuncs with preallocated scratch buffers for
  the updates and the replacing traces, float32 throughout, no Python loop over replicates
  or experts in the hot path; trials that end at different steps in different replicates
  are handled by masks);
- with native MuJoCo physics for the whole batch in one call (``mujoco.rollout``) and the
  touch test vectorised over the batch and the substeps (planar two-link kinematics,
  exact for this arm: ``World.planar_hand_position`` is tested equal to the MuJoCo
  kinematics);
- in one worker process per core (:func:`measure_peer`), each with a share of the
  replicates, since NumPy runs a single-threaded loop per call for everything but the
  matmuls. The workers set ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` /
  ``MKL_NUM_THREADS`` to 1 before NumPy loads, so that P processes on P cores do not
  oversubscribe them with BLAS threads.

What it shares with the package: the MJCF (``assets/arm.xml``, loaded and configured as
``World`` does: timestep = control period / substeps, contacts off), the world geometry
(joint ranges, handle poses, cup, radii, gaze angles, link lengths; :class:`BaselineGeometry`
reads them from a ``World`` or, with the same formulas, from the MJCF alone), the map
ranges (``PerceptionConfig.for_world``), the parameter defaults (``AgentParams``,
``PerceptionParams``, ``WorldParams.trial_timeout``). What it does not share: any JAX
computation. Importing ``mjx_reach`` loads the JAX library (the package's ``__init__``),
but the peer never builds a JAX array or starts a JAX backend: the workers build their
geometry from the MJCF with MuJoCo alone.

Physics stepping, measured (this machine: 2 cores, both loaded by another experiment, so
absolute numbers are pessimistic; min of 3 runs of 40 control periods of random EPs, each
period 5 substeps of 10 ms, the qpos of every substep collected for the touch test):

====  =====================================  ==========================================
  B   Python loop of ``mj_step`` over B      ``mujoco.rollout`` (one call, one thread,
      ``MjData`` (us per replicate-period)   persistent ``Rollout``, ``skip_checks``)
====  =====================================  ==========================================
   1  12.6                                   11.9
   4  12.0                                    9.5
  16  12.3                                    8.7
  64  12.2                                    8.4
 256  13.0                                    8.4
====  =====================================  ==========================================

The two gave bitwise equal joint angles. :class:`BatchedWorld` uses ``mujoco.rollout``
(about 1.4x faster from B = 16 on; about 1.7 us per ``mj_step`` is MuJoCo itself), with its
own thread pool off (``nthread=0``): the parallelism is one process per core. The physics
is MuJoCo's float64, as in the twin (MJX in the package runs float32).

Two float32 details, neither a change of the model:

- XLA's CPU backend flushes denormals to zero; NumPy does not, and this model makes many
  (the tails of the Gaussian codes, and the traces and updates scaled by them), each a
  microcode assist of about a hundred cycles. The training loop therefore runs under
  :func:`denormals_flushed`, like the package: 2.4x faster at B = 16, same statistics.
- The gates learn from ``h - g``, a difference of two nearly equal numbers early in
  training. :func:`posterior_shift` computes it without cancellation, so the float32 peer
  follows the float64 twin to about 1e-6 where the plain float32 difference drifted the gate
  weights by 1e-3 and swapped two rank gates within 200 steps (tests/test_peer.py); it costs
  about 5 % of a step at B = 16 (a few ``[B, E, E]`` arrays).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import math
import multiprocessing as mp
import os
import platform
import queue
import time
import traceback
from collections.abc import Iterator, Sequence
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_reach.agent import gating, noise
from mjx_reach.agent.model import AgentParams
from mjx_reach.baselines.geometry import BaselineGeometry, as_geometry
from mjx_reach.world.env import (
    CUP_REWARD,
    HANDLE_REWARD,
)
from mjx_reach.world.perception import (
    ARM_UNITS,
    GAZE_UNITS,
    MAP_SIDE,
    N_DISPLACEMENT,
    PerceptionParams,
)

F32 = np.float32
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# --------------------------------------------------------------------------- denormals
_MXCSR_FLUSH = 0x8040  # FTZ (bit 15) | DAZ (bit 6)


def _libm() -> Any:
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return None
    name = ctypes.util.find_library("m")
    return ctypes.CDLL(name) if name else None


@contextlib.contextmanager
def denormals_flushed() -> Iterator[bool]:
    """Flush denormal float results to zero and read denormal inputs as zero (SSE MXCSR
    FTZ and DAZ) in the calling thread, restored on exit; yields whether it could (Linux
    x86-64 with glibc, whose ``fenv_t`` ends with the MXCSR word).

    XLA's CPU backend computes with both set (a jitted ``1e-39 * 0.5`` is 0 in JAX), so the
    package's float32 never meets a denormal. NumPy has no such switch, and this model
    makes many: Gaussian code tails ``exp(-d^2 / 2)`` between 1e-38 and 1e-45 (about 4 %
    of the arm code) and everything multiplied by them (traces, updates). Each denormal
    operation is a microcode assist of about a hundred cycles: without the flush the
    decay of the actor traces alone took 5x the time of an ``abs`` of the same array."""
    lib = _libm()
    env = (ctypes.c_uint32 * 8)()  # fenv_t is 32 bytes on x86-64 glibc; MXCSR last
    if lib is None or lib.fegetenv(env) != 0 or (env[7] & 0x1F80) != 0x1F80:
        yield False
        return
    saved = env[7]
    env[7] = saved | _MXCSR_FLUSH
    lib.fesetenv(env)
    try:
        yield True
    finally:
        lib.fegetenv(env)
        env[7] = (env[7] & ~_MXCSR_FLUSH) | (saved & _MXCSR_FLUSH)
        lib.fesetenv(env)


# --------------------------------------------------------------------------- perception
class BatchedPerception:
    """The population codes of docs/model.md section 2 for B replicates, float32, as
    ``twin.gaussian_map`` / ``twin.arm_code`` vectorised."""

    def __init__(self, geometry: BaselineGeometry, params: PerceptionParams | None = None):
        params = params or PerceptionParams()
        self._units = np.arange(MAP_SIDE, dtype=F32)
        (lo0, hi0), (lo1, hi1) = geometry.joint_range
        self._low = np.array([lo0, lo1], F32)
        self._scale = np.array([(MAP_SIDE - 1) / (hi0 - lo0), (MAP_SIDE - 1) / (hi1 - lo1)], F32)
        s = float(params.displacement_scale)
        self._preferred = np.array([[s, 0], [0, s], [-s, 0], [0, -s], [0, 0]], F32)  # [5, 2]
        self._inv_two_width_sq = F32(1.0 / (2.0 * float(params.displacement_width) ** 2))
        # the gaze depends on the condition only: the three codes once
        gaze = np.asarray(geometry.handle_gaze, np.float64)
        (g0, h0), (g1, h1) = geometry.gaze_range
        pos = (gaze - [g0, g1]) / [h0 - g0, h1 - g1] * (MAP_SIDE - 1)  # [3, 2]
        code = np.exp(-0.5 * (np.arange(MAP_SIDE) - pos[..., None]) ** 2)  # [3, 2, 21]
        self.gaze_codes = np.einsum("ci,cj->cij", code[:, 0], code[:, 1]).reshape(-1, GAZE_UNITS)
        self.gaze_codes = self.gaze_codes.astype(F32)  # [3, 441]

    def gaze(self, condition: np.ndarray) -> np.ndarray:
        """[B, 441] eye-posture codes of conditions [B]."""
        return self.gaze_codes[condition]

    def arm(
        self,
        qpos: np.ndarray,
        hand: np.ndarray,
        target: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """[B, 2205] arm-posture codes of postures ``qpos`` [B, 2] with hand and target
        centres [B, 2]: the posture code times each of the five displacement gains."""
        b = qpos.shape[0]
        pos = (qpos.astype(F32) - self._low) * self._scale  # [B, 2]
        code = self._units - pos[..., None]  # [B, 2, 21]
        np.multiply(code, code, out=code)
        np.multiply(code, F32(-0.5), out=code)
        np.exp(code, out=code)
        d = (target - hand).astype(F32)[:, None, :] - self._preferred  # [B, 5, 2]
        gains = np.exp(-np.sum(d * d, -1) * self._inv_two_width_sq)  # [B, 5]
        # posture code [B, 21, 21] scaled by each gain: [B, 5, 21, 21]
        row = gains[:, :, None] * code[:, None, 0, :]  # [B, 5, 21]
        if out is None:
            out = np.empty((b, ARM_UNITS), F32)
        np.multiply(
            row[..., None],
            code[:, None, 1, None, :],
            out=out.reshape(b, N_DISPLACEMENT, MAP_SIDE, MAP_SIDE),
        )
        return out


# --------------------------------------------------------------------------- the agent
def _log_softmax_rows(z: np.ndarray) -> np.ndarray:
    z = z - np.max(z, axis=-1, keepdims=True)
    return z - np.log(np.sum(np.exp(z), axis=-1, keepdims=True))


def _softmax_rows(z: np.ndarray) -> np.ndarray:
    z = np.exp(z - np.max(z, axis=-1, keepdims=True))
    return z / np.sum(z, axis=-1, keepdims=True)


def posterior_shift(
    log_gates: np.ndarray, log_likelihood: np.ndarray, pair_difference: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior responsibilities ``h = softmax(log g + l)`` [b, E] (eqs. 7, 9) and their
    shift ``h - g`` [b, E] from the prior gates, the latter without cancellation.

    ``h - g`` is what the gates learn from (eqs. 10, 12). Early in training the experts'
    likelihoods ``l`` are nearly equal, so ``h`` and ``g`` agree to 1e-5 and their float32
    difference keeps only a couple of digits; the error drifts the gate weights until two
    rank potentials swap (against the float64 twin: within 200 steps). Here
    ``h_e - g_e = g_e sum_k g_k (c_e - c_k) / sum_k g_k c_k`` with ``c = exp(l - max l)``
    and ``c_e - c_k = sign(d) max(c_e, c_k) (-expm1(-|d|))``, ``d = l_e - l_k`` given
    accurately as ``pair_difference`` [b, E, E] (``[:, e, k]`` = ``l_e - l_k``). Where every
    ``c`` the gates weigh underflows the plain difference is used (no cancellation there).
    """
    log_gates = np.asarray(log_gates)
    h = _softmax_rows(log_gates + log_likelihood)
    g = np.exp(log_gates)
    c = np.exp(log_likelihood - np.max(log_likelihood, axis=-1, keepdims=True))
    d = pair_difference
    diff = np.sign(d) * np.maximum(c[:, :, None], c[:, None, :]) * -np.expm1(-np.abs(d))
    mean = np.sum(g * c, axis=-1, keepdims=True)
    tiny = np.finfo(g.dtype).tiny * 1e6
    shift = g * np.sum(g[:, None, :] * diff, axis=-1) / np.maximum(mean, tiny)
    return h, np.where(mean > tiny, shift, h - g)


def batched_normalised_noise(buffer: np.ndarray, reading: int, sigma: float) -> np.ndarray:
    """``N^o`` [B, 2] of eq. 14 for noise buffers [B, 2] under ``reading`` (a code of
    ``noise.NOISE_READINGS``), as ``twin.normalised_noise``."""
    norm = np.sqrt(np.sum(buffer * buffer, axis=-1, keepdims=True))  # [B, 1]
    if reading == noise.UNIT:
        return np.where(norm > 0, buffer / np.where(norm > 0, norm, 1), 0).astype(buffer.dtype)
    if reading == noise.CALIBRATED:  # on the scale of the stationary rms length rho
        rho = math.sqrt(2 * sigma / (3 * (2 - sigma)))
        buffer, norm = buffer / rho, norm / rho
    return np.where(norm > 1, buffer / np.maximum(norm, 1), buffer)


class BatchedAgent:
    """The mixture-of-experts actor-critic of ``twin.NumpyAgent`` for B replicates,
    float32, one parameter set for the whole batch.

    Attributes (B replicates, E experts, N = 2205 arm units, G = 441 gaze units):
      actor_w, actor_trace: [B, E, 2, N]; critic_w, critic_trace: [B, E, N].
      actor_gate_w, critic_gate_w: [B, E, G].
      noise_buffer: [B, 2]; has_previous: [B] bool.
      prev_gaze: [B, G]; prev_actor_gates, prev_actor_resp (``h^A``), prev_actor_shift
      (``h^A - g^A``, see :func:`posterior_shift`), prev_log_critic_gates,
      prev_expert_values: [B, E]; prev_value: [B].
    """

    def __init__(
        self,
        n_replicates: int,
        n_experts: int,
        params: AgentParams | None = None,
        n_inputs: int = ARM_UNITS,
        n_gaze: int = GAZE_UNITS,
    ):
        self.params = p = params or AgentParams()
        self.n_replicates, self.n_experts = b, e = int(n_replicates), int(n_experts)
        self.n_inputs, self.n_gaze = n, g = int(n_inputs), int(n_gaze)
        # parameters as Python scalars: with NumPy 2 they keep float32 arrays float32
        self._gamma = float(p.gamma)
        self._decay = float(p.gamma) * float(p.lam)
        self._eta_ae, self._eta_ce = float(p.eta_actor_expert), float(p.eta_critic_expert)
        self._eta_ag, self._eta_cg = float(p.eta_actor_gate), float(p.eta_critic_gate)
        if int(p.gating_kind) not in (gating.RANK, gating.SOFTMAX):
            raise ValueError("the NumPy peer implements rank and softmax gating only")
        self._softmax = int(p.gating_kind) == gating.SOFTMAX
        self._temperature = float(p.softmax_temperature)
        self._log_base = math.log(float(p.rank_base))
        self._rank_log_norm = math.log(sum(float(p.rank_base) ** -k for k in range(e)))
        self._distance = -0.5 * float(p.actor_distance_scale) ** 2
        self._sigma, self._noise_max = float(p.noise_sigma), float(p.noise_max)
        self._reading = int(p.noise_reading)
        self._mix = float(p.actor_gate_critic_mix)
        self._index = np.arange(e)

        self.actor_w = np.zeros((b, e, 2, n), F32)
        self.critic_w = np.zeros((b, e, n), F32)
        self.actor_gate_w = np.zeros((b, e, g), F32)
        self.critic_gate_w = np.zeros((b, e, g), F32)
        self.actor_trace = np.zeros((b, e, 2, n), F32)
        self.critic_trace = np.zeros((b, e, n), F32)
        self.noise_buffer = np.zeros((b, 2), F32)
        self.has_previous = np.zeros(b, bool)
        self.prev_gaze = np.zeros((b, g), F32)
        self.prev_actor_gates = np.zeros((b, e), F32)
        self.prev_actor_resp = np.zeros((b, e), F32)
        self.prev_actor_shift = np.zeros((b, e), F32)
        self.prev_log_critic_gates = np.zeros((b, e), F32)
        self.prev_value = np.zeros(b, F32)
        self.prev_expert_values = np.zeros((b, e), F32)
        # scratch for the in-place updates of the big arrays
        self._fresh = np.empty((b, e, 2, n), F32)
        self._abs_a = np.empty((b, e, 2, n), F32)
        self._abs_b = np.empty((b, e, 2, n), F32)
        self._mask = np.empty((b, e, 2, n), bool)
        self._critic_tmp = np.empty((b, e, n), F32)

    def initialise(self, rng: np.random.Generator) -> None:
        """Initial weights of docs/model.md section 5: gates uniform in +-init_gate_scale,
        experts uniform in +-init_expert_scale (0 by default)."""
        s, x = float(self.params.init_gate_scale), float(self.params.init_expert_scale)
        for w, scale in (
            (self.actor_gate_w, s),
            (self.critic_gate_w, s),
            (self.actor_w, x),
            (self.critic_w, x),
        ):
            w[:] = rng.uniform(-scale, scale, w.shape) if scale > 0 else 0.0

    # ----------------------------------------------------------------- forward parts
    def _log_gates(self, weights: np.ndarray, gaze: np.ndarray) -> np.ndarray:
        """[b, E] log gates of weights [b, E, G] on gaze codes [b, G] (eq. 1 or softmax)."""
        potentials = np.matmul(weights, gaze[:, :, None])[..., 0]
        if self._softmax:
            return _log_softmax_rows(potentials / F32(self._temperature))
        p_e, p_other = potentials[:, :, None], potentials[:, None, :]
        beats = (p_other > p_e) | ((p_other == p_e) & (self._index[None, :] < self._index[:, None]))
        ranks = np.sum(beats, axis=-1, dtype=F32)
        return ranks * F32(-self._log_base) - F32(self._rank_log_norm)

    def _critic(self, critic_w: np.ndarray, critic_gate_w: np.ndarray, x, xg):
        """(log gates [b, E], expert values [b, E], value [b])."""
        log_gates = self._log_gates(critic_gate_w, xg)
        expert_values = np.matmul(critic_w, x[:, :, None])[..., 0]
        value = np.sum(np.exp(log_gates) * expert_values, axis=-1)
        return log_gates, expert_values, value

    # ----------------------------------------------------------------- the step
    def step(
        self,
        x: np.ndarray,
        xg: np.ndarray,
        reward: np.ndarray,
        ended: np.ndarray,
        posture: np.ndarray,
        draw: np.ndarray,
        ability: np.ndarray | float,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """One control step of every replicate, in the order of ``NumpyAgent.step``.

        Args:
          x: [B, N] arm codes; xg: [B, G] gaze codes (after an ended trial: of the next
            trial's first posture).
          reward: [B] reward of the transition into this step; ended: [B] bool, that
            transition ended the trial.
          posture: [B, 2] joint angles normalised to [0, 1]; draw: [B, 2] ``N^rand`` in
            [-1, 1]^2; ability: [B] or scalar ``A``.

        Returns the executed actions [B, 2] in [0, 1] and a dict of td [B], expert_td,
        actor_gates, critic_gates, actor_responsibility, critic_responsibility [B, E] and
        value [B].
        """
        x = np.ascontiguousarray(x, F32)
        xg = np.ascontiguousarray(xg, F32)
        reward = np.asarray(reward, F32)
        ended = np.asarray(ended, bool)
        posture = np.asarray(posture, F32)
        ability = np.asarray(ability, F32)
        if ability.ndim == 1:
            ability = ability[:, None]
        b, e, n = self.n_replicates, self.n_experts, self.n_inputs
        learn = self.has_previous
        start = ended | ~learn

        # 2. critic forward with the weights as they stood; TD errors (eqs. 3-5)
        log_cg, expert_values, value = self._critic(self.critic_w, self.critic_gate_w, x, xg)
        td = np.where(
            ended, reward - self.prev_value, reward + self._gamma * value - self.prev_value
        )
        expert_td = np.where(
            ended[:, None],
            reward[:, None] - self.prev_expert_values,
            reward[:, None] + self._gamma * expert_values - self.prev_expert_values,
        )
        td = np.where(learn, td, F32(0))
        expert_td = np.where(learn[:, None], expert_td, F32(0))

        # 3. experts learn from the traces of t-1 (eqs. 11, 13); td = 0 where not learning
        if learn.any():
            coef = (self._eta_ae * td)[:, None, None, None]
            np.multiply(self.actor_trace, coef, out=self._abs_a)
            np.add(self.actor_w, self._abs_a, out=self.actor_w)
            np.multiply(
                self.critic_trace, (self._eta_ce * expert_td)[:, :, None], out=self._critic_tmp
            )
            np.add(self.critic_w, self._critic_tmp, out=self.critic_w)

        # 4. gates learn from the previous input (eqs. 10, 12); h^C(t) judges g^C(t-1)
        # (targets less gates without cancellation: see posterior_shift)
        critic_resp_learned, critic_shift = posterior_shift(
            self.prev_log_critic_gates,
            -0.5 * expert_td**2,
            # l_e - l_k = -(s_e - s_k)(s_e + s_k) / 2
            -0.5
            * (expert_td[:, :, None] - expert_td[:, None, :])
            * (expert_td[:, :, None] + expert_td[:, None, :]),
        )
        rate = learn.astype(F32)[:, None]
        prev_critic_gates = np.exp(self.prev_log_critic_gates)
        # (1 - m) h^A + m h^C - g^A = (1 - m) (h^A - g^A) + m ((h^C - g^C) + (g^C - g^A))
        actor_step = (1.0 - self._mix) * self.prev_actor_shift
        if self._mix:
            actor_step += self._mix * (critic_shift + (prev_critic_gates - self.prev_actor_gates))
        delta_a = (self._eta_ag * rate) * actor_step
        delta_c = (self._eta_cg * rate) * critic_shift
        self.actor_gate_w += delta_a[:, :, None] * self.prev_gaze[:, None, :]
        self.critic_gate_w += delta_c[:, :, None] * self.prev_gaze[:, None, :]

        # a new trial where the last transition ended one (or nothing came before):
        # zero traces and noise, and the critic forward again with the updated weights
        fresh_trial = np.flatnonzero(start)
        if fresh_trial.size:
            self.actor_trace[fresh_trial] = 0.0
            self.critic_trace[fresh_trial] = 0.0
            self.noise_buffer[fresh_trial] = 0.0
            lc, ev, v = self._critic(
                self.critic_w[fresh_trial],
                self.critic_gate_w[fresh_trial],
                x[fresh_trial],
                xg[fresh_trial],
            )
            log_cg[fresh_trial], expert_values[fresh_trial], value[fresh_trial] = lc, ev, v
        critic_gates = np.exp(log_cg)
        critic_resp = np.where(start[:, None], critic_gates, critic_resp_learned)

        # 5. actor forward (eq. 2), exploration noise (eq. 14), h^A (eqs. 6-7)
        log_ag = self._log_gates(self.actor_gate_w, xg)
        actor_gates = np.exp(log_ag)
        z = np.matmul(self.actor_w.reshape(b, 2 * e, n), x[:, :, None]).reshape(b, e, 2)
        with np.errstate(over="ignore"):  # exp(-z) = inf gives the sigmoid's limit 0
            a = 1.0 / (1.0 + np.exp(-z))  # [B, E, 2]
        action = np.sum(actor_gates[:, :, None] * a, axis=1)  # [B, 2]
        self.noise_buffer *= 1.0 - self._sigma
        self.noise_buffer += self._sigma * np.asarray(draw, F32)
        noise_units = self._noise_max * batched_normalised_noise(
            self.noise_buffer, self._reading, self._sigma
        )
        ep_noisy = ability * (20.0 * (action - posture)) + (1.0 - ability) * noise_units
        executed = np.clip(ep_noisy + 20.0 * posture, 0.0, 20.0) / 20.0  # [B, 2]
        u = executed[:, None, :] - a  # a^n - a_e, [B, E, 2]
        distance_sq = np.sum(u * u, axis=-1)
        # D_e^2 - D_k^2 = sum_j (a_kj - a_ej) (u_ej + u_kj)
        pair = np.sum(
            (a[:, None, :, :] - a[:, :, None, :]) * (u[:, :, None, :] + u[:, None, :, :]), axis=-1
        )
        actor_resp, actor_shift = posterior_shift(
            log_ag, self._distance * distance_sq, self._distance * pair
        )

        # 6. replacing traces: the larger in magnitude of the decayed trace and the fresh
        k = actor_resp[:, :, None] * u * a * (1.0 - a)  # [B, E, 2]
        np.multiply(k[..., None], x[:, None, None, :], out=self._fresh)
        np.multiply(self.actor_trace, self._decay, out=self.actor_trace)
        np.abs(self.actor_trace, out=self._abs_a)
        np.abs(self._fresh, out=self._abs_b)
        np.less(self._abs_a, self._abs_b, out=self._mask)
        np.copyto(self.actor_trace, self._fresh, where=self._mask)
        np.multiply(self.critic_trace, self._decay, out=self.critic_trace)
        np.multiply(critic_resp[:, :, None], x[:, None, :], out=self._critic_tmp)
        np.maximum(self.critic_trace, self._critic_tmp, out=self.critic_trace)

        self.prev_gaze[:] = xg
        self.prev_actor_gates = actor_gates
        self.prev_actor_resp = actor_resp
        self.prev_actor_shift = actor_shift
        self.prev_log_critic_gates = log_cg
        self.prev_value = value
        self.prev_expert_values = expert_values
        self.has_previous[:] = True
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
class BatchedWorld:
    """B copies of the arm in native MuJoCo (float64), one ``mujoco.rollout`` call per
    control period for the whole batch; touches and time-outs as
    ``twin.NativeWorld.step``. The state carries only time, joint angles and
    velocities (the arm has no activation state); the handle, a mocap body, takes no part
    in the physics with contacts off, so the touch test reads the handle of each
    replicate's condition from the geometry.

    Attributes:
      state: [B, nstate] MuJoCo full-physics states (time, qpos [2], qvel [2]).
      condition: [B] handle condition of each replicate's trial.
      trial_steps: [B] control steps since each trial started.
    """

    def __init__(
        self,
        n_replicates: int,
        geometry: Any = None,
        trial_timeout: float = 4.0,
    ):
        self.geometry = g = as_geometry(geometry)
        self.n_replicates = b = int(n_replicates)
        self.model = m = mujoco.MjModel.from_xml_path(g.model_path)
        m.opt.timestep = g.control_period / g.substeps
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        if m.nq != 2 or m.nv != 2 or m.nu != 2 or m.na != 0:
            raise ValueError("BatchedWorld expects the packaged 2-DOF arm (nq = nv = nu = 2)")
        self._spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.nstate = mujoco.mj_stateSize(m, self._spec)
        self._qpos = slice(1, 1 + m.nq)  # after time, in mjtState order
        self._qvel = slice(1 + m.nq, 1 + m.nq + m.nv)
        self.substeps = s = g.substeps
        self.timeout_steps = round(trial_timeout / g.control_period)
        self.low, self.high = g.joint_low, g.joint_high
        self._data = mujoco.MjData(m)
        self._models = [m] * b
        self._rollout = mj_rollout.Rollout(nthread=0)
        self.state = np.zeros((b, self.nstate))
        self._ctrl = np.zeros((b, s, m.nu))
        self._out = np.zeros((b, s, self.nstate))
        self._sensor = np.zeros((b, s, m.nsensordata))
        self._samples = np.zeros((b, s + 1, 2))
        self.condition = np.zeros(b, np.intp)
        self.trial_steps = np.zeros(b, np.int64)

    @property
    def qpos(self) -> np.ndarray:
        """[B, 2] joint angles (a copy)."""
        return self.state[:, self._qpos].copy()

    @property
    def qvel(self) -> np.ndarray:
        """[B, 2] joint velocities (a copy)."""
        return self.state[:, self._qvel].copy()

    def hand_xy(self) -> np.ndarray:
        """[B, 2] hand centres."""
        return self.geometry.hand_xy(self.state[:, self._qpos])

    def handle_xy(self) -> np.ndarray:
        """[B, 2] handle centres of the current conditions."""
        return self.geometry.handle_xy[self.condition]

    def reset_to(
        self, qpos: np.ndarray, condition: np.ndarray, index: np.ndarray | None = None
    ) -> None:
        """Start trials at rest in postures ``qpos`` [k, 2] and conditions [k] for the
        replicates ``index`` [k] (all when None); the equilibrium point is the posture."""
        index = np.arange(self.n_replicates) if index is None else np.asarray(index)
        self.state[index] = 0.0
        self.state[index, self._qpos] = qpos
        self.condition[index] = condition
        self.trial_steps[index] = 0

    def random_postures(self, rng: np.random.Generator, condition: np.ndarray) -> np.ndarray:
        """[k, 2] postures uniform over the joint ranges, none touching the cup or the
        handle of its condition [k]: vectorised rejection sampling."""
        condition = np.asarray(condition, np.intp)
        q = rng.uniform(self.low, self.high, (condition.size, 2))
        bad = np.flatnonzero(
            np.logical_or(*self.geometry.touches(self.geometry.hand_xy(q), condition))
        )
        while bad.size:
            q[bad] = rng.uniform(self.low, self.high, (bad.size, 2))
            hand = self.geometry.hand_xy(q[bad])
            bad = bad[np.logical_or(*self.geometry.touches(hand, condition[bad]))]
        return q

    def reset(
        self,
        rng: np.random.Generator,
        conditions: Sequence[int],
        index: np.ndarray | None = None,
    ) -> None:
        """Random trials for the replicates ``index`` (all when None): conditions drawn
        uniformly from ``conditions``, postures from :meth:`random_postures`."""
        index = np.arange(self.n_replicates) if index is None else np.asarray(index)
        condition = np.asarray(conditions, np.intp)[rng.integers(len(conditions), size=index.size)]
        self.reset_to(self.random_postures(rng, condition), condition, index)

    def step(self, equilibrium_point: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control period for every replicate with equilibrium points [B, 2] (rad).

        Returns (reward [B], terminated [B] bool, truncated [B] bool). The touch test reads
        the pre-step posture of every substep and the posture the period ends in; the
        handle wins over the cup in one sample and the first touching sample decides. A
        non-finite equilibrium point keeps the posture (as ``World.step``)."""
        qpos = self.state[:, self._qpos]
        ep = np.where(np.isfinite(equilibrium_point), equilibrium_point, qpos)
        self._ctrl[:] = np.clip(ep, self.low, self.high)[:, None, :]
        self._samples[:, 0] = qpos
        self._rollout.rollout(
            self._models,
            [self._data],
            self.state,
            self._ctrl,
            control_spec=int(mujoco.mjtState.mjSTATE_CTRL),
            skip_checks=True,
            nstep=self.substeps,
            initial_warmstart=None,
            state=self._out,
            sensordata=self._sensor,
            chunk_size=None,
        )
        self._samples[:, 1:] = self._out[:, :, self._qpos]
        self.state[:] = self._out[:, -1]
        on_handle, on_cup = self.geometry.touches(
            self.geometry.hand_xy(self._samples), self.condition
        )
        touching = on_handle | on_cup  # [B, S + 1]
        terminated = touching.any(axis=1)
        first = np.argmax(touching, axis=1)
        handle_first = on_handle[np.arange(self.n_replicates), first]
        reward = np.where(terminated, np.where(handle_first, HANDLE_REWARD, CUP_REWARD), 0.0)
        self.trial_steps += 1
        truncated = ~terminated & (self.trial_steps >= self.timeout_steps)
        return reward, terminated, truncated


# --------------------------------------------------------------------------- training
class BatchTrainer:
    """The full training loop of ``twin.train_reference`` for B replicates in one
    process: perception, agent step and physics, for ``steps`` control steps. Set up in
    the constructor, timed in :meth:`run`."""

    def __init__(
        self,
        n_replicates: int,
        n_experts: int,
        steps: int,
        conditions: Sequence[int] = (2,),
        seed: int = 0,
        params: AgentParams | None = None,
        perception_params: PerceptionParams | None = None,
        geometry: Any = None,
        trial_timeout: float = 4.0,
    ):
        self.params = params or AgentParams()
        self.geometry = as_geometry(geometry)
        self.steps = int(steps)
        self.conditions = tuple(int(c) for c in conditions)
        self.rng = np.random.default_rng(seed)
        self.world = BatchedWorld(n_replicates, self.geometry, trial_timeout)
        self.perception = BatchedPerception(self.geometry, perception_params)
        self.agent = BatchedAgent(n_replicates, n_experts, self.params)
        self.agent.initialise(self.rng)
        self._x = np.empty((n_replicates, ARM_UNITS), F32)

    def run(self, flush_denormals: bool = True) -> dict[str, Any]:
        """Train for ``steps`` control steps; returns handle_touches, cup_touches, trials
        (ended by a touch or a time-out), steps, replicate_steps, seconds and
        replicate_steps_per_second (of this loop alone), and flushed (whether denormals
        were flushed, as XLA does: :func:`denormals_flushed`)."""
        if not flush_denormals:
            return self._run(False)
        with denormals_flushed() as flushed:
            return self._run(flushed)

    def _run(self, flushed: bool) -> dict[str, Any]:
        world, agent, rng, p = self.world, self.agent, self.rng, self.params
        b = world.n_replicates
        low, span = self.geometry.joint_low, self.geometry.joint_high - self.geometry.joint_low
        a0, a1 = float(p.ability_start), float(p.ability_end)
        stats = dict(handle_touches=0, cup_touches=0, trials=0, steps=self.steps)
        reward = np.zeros(b)
        ended = np.ones(b, bool)
        start = time.perf_counter()
        for t in range(self.steps):
            restart = np.flatnonzero(ended)
            if restart.size:
                world.reset(rng, self.conditions, restart)
            qpos = world.qpos
            x = self.perception.arm(qpos, world.hand_xy(), world.handle_xy(), out=self._x)
            xg = self.perception.gaze(world.condition)
            ability = a0 + (a1 - a0) * t / max(self.steps - 1, 1)
            posture = (qpos - low) / span
            draw = rng.uniform(-1.0, 1.0, (b, 2))
            executed, _ = agent.step(x, xg, reward, ended, posture, draw, ability)
            reward, terminated, truncated = world.step(low + executed * span)
            ended = terminated | truncated
            stats["handle_touches"] += int(np.count_nonzero(terminated & (reward > 0)))
            stats["cup_touches"] += int(np.count_nonzero(terminated & (reward < 0)))
            stats["trials"] += int(np.count_nonzero(ended))
        elapsed = time.perf_counter() - start
        stats["replicate_steps"] = b * self.steps
        stats["seconds"] = elapsed
        stats["replicate_steps_per_second"] = b * self.steps / elapsed
        stats["flushed"] = flushed
        return stats


def train_batch(
    n_replicates: int,
    n_experts: int,
    steps: int,
    conditions: Sequence[int] = (2,),
    seed: int = 0,
    params: AgentParams | None = None,
) -> dict[str, Any]:
    """Train ``n_replicates`` replicates for ``steps`` control steps in this process;
    returns the stats of :meth:`BatchTrainer.run` (handle_touches, cup_touches, trials,
    steps, replicate_steps_per_second, ...)."""
    return BatchTrainer(n_replicates, n_experts, steps, conditions, seed, params).run()


# --------------------------------------------------------------------------- processes
def _worker(kwargs: dict[str, Any], barrier: Any, results: Any) -> None:
    """One worker: set up, wait for every other worker, train, report its timed run."""
    try:
        trainer = BatchTrainer(**kwargs)
        barrier.wait(timeout=600)
        stats = trainer.run()
        results.put(("ok", stats))
    except BaseException:  # report, never hang the parent
        results.put(("error", traceback.format_exc()))
        barrier.abort()


def measure_peer(
    n_replicates: int,
    n_experts: int,
    steps: int,
    processes: int,
    conditions: Sequence[int] = (0, 2),
    params: AgentParams | None = None,
) -> float:
    """Replicate-steps per second of the peer over ``processes`` worker processes.

    Each worker ("spawn" context: JAX may be loaded here) trains ``max(1, n_replicates //
    processes)`` replicates for ``steps`` control steps with its own seed, single-threaded
    (``OMP_NUM_THREADS`` = ``OPENBLAS_NUM_THREADS`` = ``MKL_NUM_THREADS`` = 1 in its
    environment, set before it imports NumPy). The workers set up (imports, MJCF, arrays),
    meet at a barrier, then each times its own loop; the result is the sum of the workers'
    rates (their loops run side by side from the barrier on)."""
    ctx = mp.get_context("spawn")
    per_worker = max(1, int(n_replicates) // int(processes))
    geometry = BaselineGeometry.native()
    barrier = ctx.Barrier(processes)
    results = ctx.Queue()
    saved = {k: os.environ.get(k) for k in _THREAD_VARIABLES}
    workers = []
    try:
        os.environ.update({k: "1" for k in _THREAD_VARIABLES})
        for i in range(processes):
            kwargs = dict(
                n_replicates=per_worker,
                n_experts=n_experts,
                steps=steps,
                conditions=tuple(conditions),
                seed=1000 + i,
                params=params,
                geometry=geometry,
            )
            proc = ctx.Process(target=_worker, args=(kwargs, barrier, results), daemon=True)
            proc.start()
            workers.append(proc)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    reports: list[tuple[str, Any]] = []
    try:
        while len(reports) < len(workers):
            try:
                reports.append(results.get(timeout=1.0))
            except queue.Empty:
                dead = [p.exitcode for p in workers if p.exitcode not in (None, 0)]
                if dead and results.empty():
                    raise RuntimeError(f"a peer worker died (exit codes {dead})") from None
    finally:
        complete = len(reports) == len(workers)
        for proc in workers:
            if not complete:  # a failure: the others may wait at the barrier
                proc.terminate()
            proc.join(timeout=60)
            if proc.is_alive():
                proc.terminate()
    errors = [text for kind, text in reports if kind == "error"]
    if errors:
        raise RuntimeError("a peer worker failed:\n" + errors[0])
    return float(sum(stats["replicate_steps_per_second"] for _, stats in reports))
