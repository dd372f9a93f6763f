"""Per-node observations of a robot: the input of one policy shared by designs of every shape.

A flat observation vector (joint angles, then velocities) has one layout per morphology, so a
network trained on one design cannot read another's. Here the robot is a tree of tokens instead:
one row per design-tree node (the torso, then every link with its hinge, if it has one), padded
to the design space's ``max_nodes`` with a mask, with each row's parent row so that a network can
pass messages along the tree, and each actuator's row so that it can read one action per
actuated node. Nothing in a row depends on the row's index: what tells nodes apart is their
depth, the slot they hang from, their design attributes and their state relative to the torso.

Everything is read from the compiled ``MjModel`` and the ``MjData`` of each copy: rows follow the
model's body order (for :func:`~robonet.envs.mjcf.compile_model` that is the canonical slot-path
order, the rows of the design env), joints and actuators are found through the model's tables,
and only the option values (length, size, gear, cost) come from the design. After ``mj_step``
MuJoCo's body poses and velocities still describe the state before the last substep, so
:meth:`NodeObservation.record` recomputes them (``mj_kinematics``, ``mj_comPos``, ``mj_comVel``:
a few microseconds against a control step's tens of physics passes) before copying them out; the
rest is numpy over the whole batch at once.

Keys (``n`` copies, ``N = max_nodes``, ``K = max_nodes - 1`` actuator slots):

* ``node_obs`` float32 ``[n, N, len(NODE_FEATURES)]``: see :data:`NODE_FEATURES`; the torso's row
  and padded rows are zero.
* ``root_obs`` float32 ``[n, len(ROOT_FEATURES)]``: the torso token, see :data:`ROOT_FEATURES`.
* ``node_mask`` bool ``[n, N]``; ``node_parent`` int64 ``[n, N]`` (row of the parent; -1 for the
  torso and padding); ``node_type`` int64 ``[n, N]`` (:data:`NODE_TYPES`; -1 for padding);
  ``node_depth`` (0 for the torso, -1 for padding); ``node_slot`` (slot of the parent the node hangs
  from; -1 for the torso and padding).
* ``actuator_node`` int64 ``[n, K]`` (row of actuator ``k``'s node, in the env's action order; -1
  past the design's actuators) and ``actuator_mask`` bool ``[n, K]`` (a prefix: the env's
  ``action_dim`` first entries).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from torchrl.data import Binary, Bounded, Unbounded

from robonet.envs.design import ATTRIBUTES, RobotDesign

__all__ = ["GRAPH_KEYS", "NODE_FEATURES", "NODE_TYPES", "ROOT_FEATURES", "NodeObservation", "node_path"]

NODE_FEATURES = (
    "joint_angle", "joint_velocity",                 # rad, rad/s; 0 for a welded node
    "pos_x", "pos_y", "pos_z",                       # body origin (where the link hangs) - torso, torso frame
    "tip_x", "tip_y", "tip_z",                       # the link's far end - torso, torso frame (a leaf's foot)
    "linvel_x", "linvel_y", "linvel_z",              # link centre-of-mass velocity - torso's, torso frame
    "angvel_x", "angvel_y", "angvel_z",              # link angular velocity - torso's, torso frame
    "axis_x", "axis_y", "axis_z",                    # hinge axis in the torso frame; 0 for a welded node
    "range_low", "range_high",                       # hinge range, rad; 0 for a welded node
    *ATTRIBUTES,                                     # length, size (radius), gear, cost code
)
"""Columns of ``node_obs`` (per node; all float32)."""

ROOT_FEATURES = (
    "height",                                        # torso height above the terrain below it, m
    "gravity_x", "gravity_y", "gravity_z",           # unit gravity direction in the torso frame
    "forward_x", "forward_y", "forward_z",           # the terrain's forward direction in the torso frame
    "linvel_x", "linvel_y", "linvel_z",              # torso linear velocity, torso frame
    "angvel_x", "angvel_y", "angvel_z",              # torso angular velocity, torso frame
)
"""Columns of ``root_obs`` (the torso token)."""

NODE_TYPES = ("torso", "hinge", "welded")
"""``node_type`` values 0, 1, 2: the torso, a link on a hinge (actuated), a welded link."""

GRAPH_KEYS = ("node_obs", "root_obs", "node_mask", "node_parent", "node_type", "node_depth", "node_slot",
              "actuator_node", "actuator_mask")
"""The observation keys a graph policy reads, in the order its ``forward`` takes them."""

_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def node_path(name: str) -> tuple[int, ...]:
    """Slot path of a body named by :func:`~robonet.envs.mjcf.node_name`: ``torso`` -> (), ``link_0_2`` -> (0, 2)."""
    if name == "torso":
        return ()
    parts = name.split("_")
    if parts[0] != "link" or len(parts) < 2 or not all(p.isdigit() for p in parts[1:]):
        raise ValueError(f"body {name!r} is not named as a design node; expected 'torso' or 'link_<slot>_<slot>...'")
    return tuple(int(p) for p in parts[1:])


def _block(ids: np.ndarray) -> slice | np.ndarray:
    """A slice when the ids are consecutive (a view, no gather), else the index array."""
    if ids.size and np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)):
        return slice(int(ids[0]), int(ids[0]) + ids.size)
    return ids


class NodeObservation:
    """The per-node observation of ``num_envs`` copies of one design's model.

    Built once per env; :meth:`record` copies one stepped ``MjData``'s body state into the batch
    buffers, :meth:`observe` turns the buffers into the ``node_obs``/``root_obs`` arrays of the whole
    batch, and :meth:`tensors` adds the static layout (masks, parents, types, depths, slots,
    actuator rows).

    Args:
        design: the design the model was compiled from (its option values fill the attribute columns;
            its node set must be the model's robot bodies).
        model: the compiled model; the robot's bodies are named as :func:`~robonet.envs.mjcf.node_name`
            names them, each with at most one hinge (or slide) joint.
        num_envs: how many ``MjData`` copies the batch holds.
        forward: the terrain's forward direction (world frame), given in the torso frame in ``root_obs``.
    """

    def __init__(self, design: RobotDesign, model: mujoco.MjModel, num_envs: int,
                 forward: Sequence[float] = (1.0, 0.0, 0.0)):
        m = model
        torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        if torso < 0:
            raise ValueError("the model has no body named 'torso'")
        bodies = np.flatnonzero(m.body_rootid == torso)  # the robot, in the model's (depth-first) body order
        paths = [node_path(m.body(int(b)).name) for b in bodies]
        if sorted(paths) != list(design.paths):
            raise ValueError(f"the model's bodies {sorted(paths)} are not the design's nodes {list(design.paths)}")
        N = self.max_nodes = design.space.max_nodes
        K = self.max_actuators = N - 1
        B = self.num_nodes = len(bodies)
        self.num_envs = n = int(num_envs)
        row = {int(b): i for i, b in enumerate(bodies)}
        self.paths = tuple(paths)

        parent = np.full(N, -1, dtype=np.int64)
        node_type = np.full(N, -1, dtype=np.int64)
        depth = np.full(N, -1, dtype=np.int64)
        slot = np.full(N, -1, dtype=np.int64)
        static = np.zeros((B, 6))  # range_low, range_high, then the attributes
        hinge_rows, hinge_joints = [], []
        for i, (b, p) in enumerate(zip(bodies, paths)):
            b = int(b)
            joints = [j for j in range(m.njnt) if m.jnt_bodyid[j] == b and int(m.jnt_type[j]) in _JOINTS]
            if len(joints) > 1:
                raise ValueError(f"body {m.body(b).name!r} has {len(joints)} joints; a design node has at most one")
            depth[i], node_type[i] = len(p), 0 if not p else (1 if joints else 2)
            if p:
                parent[i], slot[i] = row[int(m.body_parentid[b])], p[-1]
                static[i, 2:] = [design.value(p, a) for a in ATTRIBUTES]
            if joints:
                hinge_rows.append(i)
                hinge_joints.append(joints[0])
                static[i, :2] = m.jnt_range[joints[0]] if m.jnt_limited[joints[0]] else 0.0
        mask = node_type >= 0
        actuator_node = np.full(K, -1, dtype=np.int64)
        for a in range(m.nu):
            if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
                raise ValueError(f"actuator {m.actuator(a).name!r} drives no joint; node observations need joint motors")
            actuator_node[a] = row[int(m.jnt_bodyid[m.actuator_trnid[a, 0]])]
        self._static = {
            "node_mask": torch.from_numpy(mask), "node_parent": torch.from_numpy(parent),
            "node_type": torch.from_numpy(node_type), "node_depth": torch.from_numpy(depth),
            "node_slot": torch.from_numpy(slot), "actuator_node": torch.from_numpy(actuator_node),
            "actuator_mask": torch.from_numpy(actuator_node >= 0),
        }
        self.max_slots = design.space.max_slots

        self._model, self._torso = m, torso
        self._bodies = _block(bodies)
        hinge_joints = np.asarray(hinge_joints, dtype=np.int64)
        self._joints = _block(hinge_joints)
        self._hinge_rows = np.asarray(hinge_rows, dtype=np.int64)
        self._qadr, self._dadr = m.jnt_qposadr[hinge_joints], m.jnt_dofadr[hinge_joints]
        self._length = static[:, 2 + ATTRIBUTES.index("length")][None, :, None]  # [1, B, 1]; the torso's is 0
        self._static_cols = static
        f = np.asarray(forward, dtype=float).reshape(3)
        self._forward = (f / np.linalg.norm(f))[None, None, :]
        # Batch buffers of the copies' body state, filled row by row by record().
        self._xpos, self._xipos = np.zeros((n, B, 3)), np.zeros((n, B, 3))
        self._xmat, self._cvel = np.zeros((n, B, 9)), np.zeros((n, B, 6))
        self._com, self._xaxis = np.zeros((n, 3)), np.zeros((n, len(hinge_joints), 3))
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # the last (node_obs, root_obs) returned
        self._views: dict[int, tuple] = {}  # row -> (its MjData, views into it), so a step needs no attribute lookups
        self._sliced = isinstance(self._bodies, slice) and isinstance(self._joints, slice)

    # -- per copy -------------------------------------------------------------------------------
    def record(self, row: int, data: mujoco.MjData) -> None:
        """Bring ``data``'s body poses and velocities up to its current ``qpos``/``qvel`` and copy them out."""
        m = self._model
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)
        mujoco.mj_comVel(m, data)
        if self._sliced:
            cached = self._views.get(row)
            if cached is None or cached[0] is not data:
                cached = self._views[row] = (data, *self._sources(data))
            xpos, xipos, xmat, cvel, com, xaxis = cached[1:]
        else:
            xpos, xipos, xmat, cvel, com, xaxis = self._sources(data)
        self._xpos[row], self._xipos[row], self._xmat[row], self._cvel[row] = xpos, xipos, xmat, cvel
        self._com[row] = com
        if xaxis.size:
            self._xaxis[row] = xaxis

    def _sources(self, data: mujoco.MjData) -> tuple[np.ndarray, ...]:
        """The arrays of ``data`` that :meth:`record` copies: views when the robot's bodies and joints are
        consecutive ids (as compiled models have them), else fresh gathers."""
        b, j = self._bodies, self._joints
        return (data.xpos[b], data.xipos[b], data.xmat[b], data.cvel[b], data.subtree_com[self._torso],
                data.xaxis[j])

    # -- whole batch ----------------------------------------------------------------------------
    def observe(self, qpos: np.ndarray, qvel: np.ndarray, height: np.ndarray,
                keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(node_obs [n, N, F], root_obs [n, R])`` of the recorded copies (fresh float32 arrays).

        ``qpos``/``qvel`` are the batch's ``[n, nq]``/``[n, nv]`` states (as recorded), ``height`` the
        torso's height above the terrain ``[n]``; rows where ``keep`` is true get the previous call's
        values instead (the env keeps a blown-up or skipped copy's last observation).
        """
        n, B = self.num_envs, self.num_nodes
        xpos, xmat = self._xpos, self._xmat
        R = xmat[:, 0].reshape(n, 3, 3)                                   # torso frame -> world (row-major)
        tip = xpos + xmat[:, :, 0::3] * self._length                     # each link runs along its body's +x
        w = self._cvel[:, :, :3]
        v = self._cvel[:, :, 3:] + np.cross(w, self._xipos - self._com[:, None])   # at each body's COM
        origin = xpos[:, :1]
        vecs = np.concatenate([xpos - origin, tip - origin, v - v[:, :1], w - w[:, :1], self._xaxis,
                               np.broadcast_to(self._forward, (n, 1, 3)), qvel[:, None, :3]], axis=1)
        local = vecs @ R                                                  # row vectors: v_local = R^T v
        pos, tip_l, lin, ang = local[:, :B], local[:, B:2 * B], local[:, 2 * B:3 * B], local[:, 3 * B:4 * B]
        J = self._xaxis.shape[1]
        joint = np.zeros((n, B, 5))                                       # angle, velocity, axis (3)
        if J:
            h = self._hinge_rows
            joint[:, h, 0] = qpos[:, self._qadr]
            joint[:, h, 1] = qvel[:, self._dadr]
            joint[:, h, 2:] = local[:, 4 * B:4 * B + J]
        node_obs = np.zeros((n, self.max_nodes, len(NODE_FEATURES)), dtype=np.float32)
        node_obs[:, :B] = np.concatenate([joint[..., :2], pos, tip_l, lin, ang, joint[..., 2:],
                                          np.broadcast_to(self._static_cols, (n, B, 6))], axis=-1)
        fwd, vel = local[:, 4 * B + J], local[:, 4 * B + J + 1]
        root_obs = np.concatenate([height[:, None], -R[:, 2, :], fwd, vel, qvel[:, 3:6]], axis=1).astype(np.float32)
        if keep is not None and self.last is not None:
            node_obs[keep], root_obs[keep] = self.last[0][keep], self.last[1][keep]
        self.last = (node_obs, root_obs)
        return node_obs, root_obs

    @property
    def layout_keys(self) -> tuple[str, ...]:
        """The entries that describe the design's tree, the same in every row at every step."""
        return tuple(self._static)

    def tensors(self, node_obs: np.ndarray, root_obs: np.ndarray) -> dict[str, torch.Tensor]:
        """The observation entries of the batch: ``node_obs``, ``root_obs`` and fresh copies of the layout."""
        n = self.num_envs
        out = {"node_obs": torch.from_numpy(node_obs), "root_obs": torch.from_numpy(root_obs)}
        out.update({k: v.expand(n, -1).clone() for k, v in self._static.items()})
        return out

    def specs(self, device: torch.device | str = "cpu") -> dict:
        """The TorchRL specs of :meth:`tensors`'s entries, for the env's observation spec."""
        n, N, K = self.num_envs, self.max_nodes, self.max_actuators

        def ints(low, high, *shape):
            return Bounded(low=low, high=high, shape=(n, *shape), dtype=torch.int64, device=device)

        return {
            "node_obs": Unbounded((n, N, len(NODE_FEATURES)), dtype=torch.float32, device=device),
            "root_obs": Unbounded((n, len(ROOT_FEATURES)), dtype=torch.float32, device=device),
            "node_mask": Binary(shape=(n, N), dtype=torch.bool, device=device),
            "node_parent": ints(-1, N - 1, N),
            "node_type": ints(-1, len(NODE_TYPES) - 1, N),
            "node_depth": ints(-1, N - 1, N),
            "node_slot": ints(-1, self.max_slots - 1, N),
            "actuator_node": ints(-1, N - 1, K),
            "actuator_mask": Binary(shape=(n, K), dtype=torch.bool, device=device),
        }
