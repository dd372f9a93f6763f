"""A batched MuJoCo locomotion env for one design on one terrain, with little per-step overhead.

One ``MjModel`` and ``num_envs`` ``MjData`` live in this process; a step sets the controls,
calls raw ``mujoco.mj_step(model, data, nstep=frame_skip)`` per copy (optionally over a few
threads: ``mj_step`` releases the GIL) and does the rest in vectorised numpy on preallocated
buffers. Cost then grows with physics, not with TorchRL calls: one ``step`` of the batch pays
TorchRL's fixed overhead once for ``num_envs`` env steps.

Reward (the paper's reading of Ant-v5): ``forward_reward_weight * v_forward + healthy_reward *
healthy - ctrl_cost_weight * |a|^2 - contact_cost_weight * |clip(cfrc_ext)|^2``, with
``v_forward`` the torso's speed along the terrain's forward direction; the defaults are the
paper's (0.5 healthy, no control or contact cost; :class:`LocomotionSettings`),
:data:`ANT_V5_REWARD` gives Gymnasium's.

An episode *terminates* when the torso touches the ground (contact with a worldbody geom:
valid on any terrain, unlike a world-z range, which breaks on an incline), or when the
physics blows up; it is *truncated* after ``max_episode_steps``. MuJoCo silently resets an
``MjData`` whose state turns bad (a bad-QPOS/QVEL/QACC warning), teleporting the robot and
faking a huge forward speed; this env detects that (the warning counters move, or the simulated
clock falls behind), ends the episode with reward 0 and returns the previous observation, so no
non-finite or teleported state reaches the learner. A torso more than :data:`FALL_THROUGH_DEPTH`
below the terrain's height has fallen through a floor that does not collide (a terrain's geom
without ``conaffinity=1``): the step raises :class:`FellThroughFloor`, so the evaluation fails
with that reason rather than earning the healthy reward while it falls.
"""

from __future__ import annotations

import concurrent.futures
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from robonet.envs.design import RobotDesign
from robonet.envs.locomotion_settings import ANT_V5_REWARD, INTEGRATORS, LocomotionSettings, positive_int
from robonet.envs.mjcf import SPAWN_CLEARANCE, GroundClearance, compile_model
from robonet.envs.node_observation import NodeObservation
from robonet.envs.terrains import Terrain, resolve_terrain

__all__ = ["LocomotionEnv", "LocomotionSettings", "ANT_V5_REWARD", "INTEGRATORS", "FellThroughFloor"]

#: A torso this far (metres) below the terrain's height has gone through the floor, not into a dip.
FALL_THROUGH_DEPTH = 1.0

_BAD = (int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQVEL),
        int(mujoco.mjtWarning.mjWARN_BADQACC))


class LocomotionEnv(EnvBase):
    """``num_envs`` copies of one design walking on one terrain; batch size ``[num_envs]``.

    Keys: ``"observation"`` float32 ``[N, obs_dim]`` = torso height above the terrain, torso
    quaternion, joint angles, torso linear (world) and angular (local) velocity, joint
    velocities, and with ``include_contact_forces`` the clipped external forces of every
    body; ``"action"`` ``[N, nu]`` in [-1, 1]; ``"reward"``; ``"done"``/``"terminated"``/
    ``"truncated"``; ``"forward_distance"`` (m along the terrain's forward direction since the
    episode's reset) and ``"forward_speed"`` (m/s over the last step). Partial resets go
    through ``"_reset"``, partial steps through ``"_step"``.

    With ``node_observations=True`` the env also returns the robot as a padded tree of per-node
    tokens (``node_obs``, ``root_obs``, masks, parents, actuator rows: the keys of
    :data:`~robonet.envs.node_observation.GRAPH_KEYS`, see :mod:`robonet.envs.node_observation`),
    the input of a policy shared by designs of every shape. Off by default: it costs a few
    kinematics passes and numpy operations per step.

    Args:
        design: the robot; one ``MjModel`` is compiled from it (with the terrain) and shared.
        terrain: a registered terrain name, a :class:`~robonet.envs.terrains.Terrain`, or a
            mapping ``{"name": ..., **params}``.
        num_envs: copies stepped together (the batch size).
        seed: seeds the reset noise; ``None`` draws fresh entropy.
        settings: the task and simulation options (:class:`LocomotionSettings`; its defaults
            when ``None``).
        device: where the output tensors live (the physics always runs on the CPU).
        **overrides: fields of :class:`LocomotionSettings` to change, e.g.
            ``max_episode_steps=250`` or ``**ANT_V5_REWARD``.
    """

    batch_locked = True
    # Frame skipping happens inside mj_step(nstep=...); this tells EnvBase not to wrap us in a
    # FrameSkipTransform (it does so for any env with a ``frame_skip`` attribute > 1).
    _has_frame_skip = True

    def __init__(
        self,
        design: RobotDesign,
        terrain: str | Terrain = "flat",
        num_envs: int = 1,
        *,
        seed: int | None = None,
        settings: LocomotionSettings | None = None,
        device: str | torch.device = "cpu",
        **overrides: Any,
    ):
        if not isinstance(design, RobotDesign):
            raise TypeError(f"design must be a RobotDesign, got {type(design).__name__}")
        num_envs = positive_int("num_envs", num_envs)
        if settings is None:
            settings = LocomotionSettings()
        elif not isinstance(settings, LocomotionSettings):
            raise TypeError(f"settings must be a LocomotionSettings, got {type(settings).__name__}")
        s = self.settings = settings.replace(**overrides)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.design = design
        self.terrain = resolve_terrain(terrain)
        self.num_envs = num_envs
        self.substeps = s.frame_skip  # not "frame_skip": see _has_frame_skip
        self.max_episode_steps = s.max_episode_steps
        self.num_threads = min(s.num_threads, num_envs)
        self.healthy_reward = s.healthy_reward
        self.forward_reward_weight = s.forward_reward_weight
        self.ctrl_cost_weight = s.ctrl_cost_weight
        self.contact_cost_weight = s.contact_cost_weight
        self.reset_noise_scale = s.reset_noise_scale
        self.include_contact_forces = s.include_contact_forces
        self.integrator = s.integrator
        # No robot of capsules runs at 50 m/s: a torso faster than this is physics diverging in the
        # steps before MuJoCo notices (a huge gear on a tiny link), and must not be paid as progress.
        self.max_speed = s.max_speed
        self.blowups = 0  # episodes ended because the physics diverged, since construction

        m = self.model = compile_model(design, self.terrain)
        m.opt.integrator = INTEGRATORS[s.integrator]
        self.dt = float(m.opt.timestep) * self.substeps
        self._datas = [mujoco.MjData(m) for _ in range(num_envs)]
        # Live numpy views into each MjData, made once: attribute access costs ~0.3 us per call.
        self._views = [(d, d.ctrl, d.qpos, d.qvel, d.warning.number) for d in self._datas]
        self._init_qpos = m.key_qpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "spawn")].copy()
        self._clearance = GroundClearance(m)
        self._torso_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "torso_geom")
        self._ground = (m.geom_bodyid == 0).tolist()  # geoms of the worldbody: the terrain
        forward = np.asarray(self.terrain.forward, dtype=float).reshape(-1)
        if forward.shape != (3,) or not np.linalg.norm(forward) > 0:
            raise ValueError(f"terrain {self.terrain!r} has forward {self.terrain.forward!r}; it must be a nonzero 3-vector")
        self._forward = forward / np.linalg.norm(forward)
        self._forward_per_dt = self._forward / self.dt
        self._need_cfrc = self.include_contact_forces or self.contact_cost_weight != 0.0
        self._pool = concurrent.futures.ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        # Python ints: indexing lists and arrays with numpy integers costs several times more.
        self._chunks = [c.tolist() for c in np.array_split(np.arange(num_envs), self.num_threads)]
        self._b = _Batch(num_envs, m)
        self.obs_dim = 1 + (m.nq - 3) + m.nv + (self._b.cfrc.shape[1] if self.include_contact_forces else 0)
        self.action_dim = m.nu
        self.node_observation = NodeObservation(design, m, num_envs, self._forward) if s.node_observations else None

        n = num_envs
        self.observation_spec = Composite(
            observation=Unbounded((n, self.obs_dim), dtype=torch.float32, device=self.device),
            forward_distance=Unbounded((n, 1), dtype=torch.float32, device=self.device),
            forward_speed=Unbounded((n, 1), dtype=torch.float32, device=self.device),
            **({} if self.node_observation is None else self.node_observation.specs(self.device)),
            shape=(n,),
            device=self.device,
        )
        self.action_spec = Bounded(-1.0, 1.0, (n, m.nu), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded((n, 1), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            {k: Categorical(2, (n, 1), dtype=torch.bool, device=self.device)
             for k in ("done", "terminated", "truncated")},
            shape=(n,),
            device=self.device,
        )
        self._rng = np.random.default_rng()
        self._reset_rows(list(range(n)), noise=False)  # valid states before the first reset; no draws
        self._b.obs = self._observe()
        self._node_entries(self._b.obs)
        self._set_seed(seed)

    # -- physics -----------------------------------------------------------------------------
    def _advance(self, rows) -> None:
        """Step the copies in ``rows``; record their state, torso contact and blow-ups."""
        m, nsub, tid, views, b = self.model, self.substeps, self._torso_geom, self._views, self._b
        late = (nsub - 0.5) * m.opt.timestep
        act, qpos, qvel, warn, blown, fell = b.act, b.qpos, b.qvel, b.warn, b.blown, b.fell
        nodes = self.node_observation
        for i in rows:
            d, ctrl, dq, dv, dw = views[i]
            ctrl[:] = act[i]
            t0 = d.time
            mujoco.mj_step(m, d, nsub)
            # MuJoCo resets a diverging MjData: its bad-state counters move (they restart at 1 after
            # the reset's clear, hence "!=") or its clock falls behind.
            w = dw.tolist()
            w = w[_BAD[0]] + w[_BAD[1]] + w[_BAD[2]]
            if w != warn[i] or d.time < t0 + late:
                blown[i] = b.any_blown = True
            warn[i] = w
            if self._need_cfrc:
                mujoco.mj_rnePostConstraint(m, d)
                b.cfrc[i] = d.cfrc_ext[1:].ravel()
            qpos[i] = dq
            qvel[i] = dv
            if nodes is not None:
                nodes.record(i, d)
            fell[i] = bool(d.ncon) and self._torso_on_ground(d.contact.geom.ravel().tolist(), tid)

    def _fell_through(self, row: int, obs: np.ndarray, elapsed: np.ndarray) -> None:
        """A torso far below the ground went through the floor: no episode of this terrain means anything."""
        x, y = self._b.qpos[row, :2]
        name = self.terrain.name or repr(self.terrain)
        raise FellThroughFloor(
            f"the torso is {-float(obs[row, 0]):.1f} m below the height() of terrain {name!r} at ({x:.2f}, {y:.2f}) after "
            f"{int(elapsed[row])} steps: the robot fell through the floor, whose geoms there do not hold it (give a "
            f"terrain's geoms conaffinity=1; robonet.envs.preflight.check_terrain checks a terrain)")

    def _torso_on_ground(self, pairs: list, tid: int) -> bool:
        if tid not in pairs:
            return False
        ground = self._ground
        return any(ground[b if a == tid else a] for a, b in zip(pairs[::2], pairs[1::2], strict=True) if tid in (a, b))

    def _reset_rows(self, rows: list, noise: bool = True) -> None:
        m, s, b = self.model, self.reset_noise_scale if noise else 0.0, self._b
        for i in rows:
            d = self._datas[i]
            mujoco.mj_resetData(m, d)  # also clears the warning counters
            b.warn[i] = 0
            qpos = self._init_qpos + self._rng.uniform(-s, s, m.nq)
            qpos[3:7] /= np.linalg.norm(qpos[3:7])
            d.qpos[:] = qpos
            d.qvel[:] = s * self._rng.standard_normal(m.nv)
            mujoco.mj_kinematics(m, d)
            lift = self._clearance.lift(d, self.terrain, SPAWN_CLEARANCE)  # noise must not push a limb into the ground
            if lift > 0:
                d.qpos[2] += lift
            mujoco.mj_forward(m, d)
            if self._need_cfrc:
                mujoco.mj_rnePostConstraint(m, d)
                b.cfrc[i] = d.cfrc_ext[1:].ravel()
            b.qpos[i] = d.qpos
            b.qvel[i] = d.qvel
            if self.node_observation is not None:
                self.node_observation.record(i, d)
            b.start[i] = b.prev[i] = d.qpos[:3]
        # The arrays below were handed out as tensors: replace them instead of writing into them.
        b.elapsed = b.elapsed.copy()
        b.elapsed[rows] = 0
        b.terminated, b.truncated, b.distance = b.terminated.copy(), b.truncated.copy(), b.distance.copy()
        b.terminated[rows] = b.truncated[rows] = False
        b.distance[rows] = 0.0

    def _observe(self) -> np.ndarray:
        b = self._b
        q = b.qpos
        parts = [(q[:, 2] - self.terrain.height(q[:, 0], q[:, 1]))[:, None], q[:, 3:], b.qvel]
        if self.include_contact_forces:
            parts.append(np.clip(b.cfrc, -1.0, 1.0))
        return np.concatenate(parts, axis=1).astype(np.float32)

    def _node_entries(self, obs: np.ndarray, keep: np.ndarray | None = None) -> dict:
        """The per-node entries (none when off); rows in ``keep`` repeat their last values."""
        nodes = self.node_observation
        if nodes is None:
            return {}
        return nodes.tensors(*nodes.observe(self._b.qpos, self._b.qvel, obs[:, 0], keep))

    # -- EnvBase -----------------------------------------------------------------------------
    def _step(self, tensordict):
        b = self._b
        np.clip(tensordict.get("action").detach().cpu().numpy(), -1.0, 1.0, out=b.act)
        partial = tensordict.get("_step", None)
        if partial is not None:
            active = partial.reshape(self.num_envs).cpu().numpy()
            chunks = [[i for i in c if active[i]] for c in self._chunks]
        else:
            active, chunks = None, self._chunks
        if self._pool is None:
            self._advance(chunks[0])
        else:
            list(self._pool.map(self._advance, chunks))

        # Few, whole-batch numpy operations: each one costs microseconds, whatever the batch size.
        q, v = b.qpos, b.qvel
        pos = q[:, :3]
        speed = (pos - b.prev) @ self._forward_per_dt
        distance = (pos - b.start) @ self._forward
        b.prev[:] = pos
        terminated = b.fell.copy()
        bad = None
        runaway = np.abs(speed) > self.max_speed
        if b.any_blown or runaway.any() or not (np.isfinite(q.sum()) and np.isfinite(v.sum())):
            bad = b.blown | runaway | ~(np.isfinite(q).all(axis=1) & np.isfinite(v).all(axis=1))
            terminated |= bad
            self.blowups += int(bad.sum()) if active is None else int((bad & active).sum())
            b.blown[:] = b.any_blown = False
        reward = speed * self.forward_reward_weight + self.healthy_reward
        if terminated.any():
            reward[terminated] -= self.healthy_reward
        if self.ctrl_cost_weight:
            reward -= self.ctrl_cost_weight * np.square(b.act).sum(axis=1)
        if self.contact_cost_weight:
            reward -= self.contact_cost_weight * np.square(np.clip(b.cfrc, -1.0, 1.0)).sum(axis=1)
        obs = self._observe()
        elapsed = b.elapsed + 1
        keep = None
        if bad is not None or active is not None:
            # A blown-up (or skipped) row keeps its last observation and distance and earns nothing.
            keep = bad if active is None else (~active if bad is None else bad | ~active)
            obs[keep] = b.obs[keep]
            distance[keep] = b.distance[keep]
            speed[keep] = reward[keep] = 0.0
            if active is not None:
                terminated[~active] = b.terminated[~active]
                elapsed[~active] = b.elapsed[~active]
        sunk = obs[:, 0] < -FALL_THROUGH_DEPTH
        if sunk.any() and (active is None or (sunk & active).any()):
            self._fell_through(int(np.flatnonzero(sunk if active is None else sunk & active)[0]), obs, elapsed)
        truncated = elapsed >= self.max_episode_steps
        b.obs, b.distance, b.elapsed, b.terminated, b.truncated = obs, distance, elapsed, terminated, truncated
        return self._out({
            "observation": torch.from_numpy(obs),
            "reward": torch.from_numpy(reward.astype(np.float32)[:, None]),
            "done": torch.from_numpy((terminated | truncated)[:, None]),
            "terminated": torch.from_numpy(terminated[:, None]),
            "truncated": torch.from_numpy(truncated[:, None]),
            "forward_distance": torch.from_numpy(distance.astype(np.float32)[:, None]),
            "forward_speed": torch.from_numpy(speed.astype(np.float32)[:, None]),
            **self._node_entries(obs, keep),
        })

    def _out(self, source: dict) -> TensorDict:
        # The entries are fresh tensors of the right shapes, so skip TensorDict's checks.
        td = TensorDict._new_unsafe(source, batch_size=self.batch_size)
        return td if self.device.type == "cpu" else td.to(self.device)

    def _reset(self, tensordict=None, **kwargs):
        if tensordict is not None and "_reset" in tensordict.keys():
            rows = np.flatnonzero(tensordict.get("_reset").reshape(self.num_envs).cpu().numpy()).tolist()
        else:
            rows = list(range(self.num_envs))
        return self._out(self._reset_entries(rows))

    def _step_and_maybe_reset(self, tensordict):
        """A step, then the copies that ended reset: what ``EnvBase`` gives, without its generic merge.

        ``EnvBase`` resets through ``reset(select_reset_only=True)`` and merges the reset values into
        every key with ``TensorDict.where`` plus its checks, about half the cost of the reset itself
        here. This writes the reset rows of the observation, done and distance keys directly (the
        design's layout is the same in every row, so it is left as it is); the returned tensordicts
        are equal to ``EnvBase``'s, key for key (tested). Hooks, another device and subclasses
        that reset differently take ``EnvBase``'s way.
        """
        if (self._post_step_mdp_hooks is not None or self.device.type != "cpu"
                or type(self)._reset is not LocomotionEnv._reset):
            return super()._step_and_maybe_reset(tensordict)
        tensordict = self.step(tensordict)
        following = self._step_mdp(tensordict)
        done = following.get("done").reshape(self.num_envs)
        if bool(done.any()):
            fresh = self._reset_entries(np.flatnonzero(done.numpy()).tolist())
            layout = self.node_observation.layout_keys if self.node_observation is not None else ()
            every = bool(done.all())
            for key in list(following.keys()):
                if key in layout or (every and key not in fresh):
                    continue
                # A key the reset does not give (the action) is zeroed in a partial reset and kept when
                # every row resets, as EnvBase's merge does.
                old = following.get(key)
                value = fresh.get(key, torch.zeros((), dtype=old.dtype))
                following.set(key, torch.where(done.reshape(-1, *(1,) * (old.ndim - 1)), value, old))
        return tensordict, following

    def _reset_entries(self, rows: list) -> dict:
        """Reset the copies in ``rows``; the entries of a reset tensordict (every row's current values)."""
        self._reset_rows(rows)
        b = self._b
        b.obs = obs = self._observe()
        return {
            "observation": torch.from_numpy(obs),
            "done": torch.from_numpy((b.terminated | b.truncated)[:, None]),
            "terminated": torch.from_numpy(b.terminated[:, None]),
            "truncated": torch.from_numpy(b.truncated[:, None]),
            "forward_distance": torch.from_numpy(b.distance.astype(np.float32)[:, None]),
            "forward_speed": torch.zeros((self.num_envs, 1)),
            **self._node_entries(obs),
        }

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def set_generator(self, rng: np.random.Generator) -> None:
        """Draw the reset noise from ``rng`` from now on (a Gymnasium env's ``np_random``);
        ``default_rng(s)`` is what ``seed=s`` gives."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self._rng = rng

    def close(self, *, raise_if_closed: bool = True) -> None:
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        super().close(raise_if_closed=raise_if_closed)

    # -- conveniences ------------------------------------------------------------------------
    def data(self, index: int = 0) -> mujoco.MjData:
        """The ``MjData`` of copy ``index`` (for rendering or inspection; do not step it)."""
        return self._datas[index]

    @property
    def forward_direction(self) -> np.ndarray:
        return self._forward.copy()

    def __repr__(self) -> str:
        return (f"LocomotionEnv({self.design.num_nodes} nodes, terrain={self.terrain!r}, num_envs={self.num_envs}, "
                f"obs_dim={self.obs_dim}, action_dim={self.action_dim}, dt={self.dt:g})")



class FellThroughFloor(RuntimeError):
    """The torso sank far below the terrain's height: its floor does not collide with the robot.
    Raised from a step, so the evaluation fails with this reason instead of earning the healthy
    reward while it falls forever."""


class _Batch:
    """The batch's numpy state. A plain object: setting attributes of an EnvBase (an nn.Module)
    costs ~10 us each, which a step would pay several times."""

    def __init__(self, n: int, m: mujoco.MjModel):
        self.qpos, self.qvel = np.zeros((n, m.nq)), np.zeros((n, m.nv))
        self.cfrc = np.zeros((n, 6 * (m.nbody - 1)))
        self.act = np.zeros((n, m.nu))
        self.fell, self.blown = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.any_blown = False
        self.warn = [0] * n  # bad-state warning count of each MjData after its last step
        self.start, self.prev = np.zeros((n, 3)), np.zeros((n, 3))  # torso at the reset, and before this step
        self.elapsed = np.zeros(n, dtype=np.int64)
        self.terminated, self.truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.distance = np.zeros(n)
        self.obs = np.zeros((n, 0), dtype=np.float32)  # the last observation returned
