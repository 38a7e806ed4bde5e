"""The Fetch robot and N free blocks on the ``mujoco`` bindings: the machinery under every task.

:class:`FetchBlocksBaseEnv` owns the simulation: it builds the scene, applies actions,
reads observations (vectorised over blocks, no per-block Python), resets, renders, and
handles the padding of observations to ``max_blocks`` and the activation of a subset of
the blocks (for a number of blocks drawn per episode).  Tasks subclass it and fill in the
named hooks ``_sample_goal``, ``_place_blocks``, ``_is_success`` and ``compute_reward``.

It follows gymnasium-robotics' goal-env protocol (Dict observation with ``observation``,
``achieved_goal``, ``desired_goal``; ``compute_reward`` / ``compute_terminated`` /
``compute_truncated``) without importing gymnasium-robotics, whose import registers about a
hundred unrelated envs and prints a notice.  Nor does it use its ``mujoco_utils`` joint
helpers, which fail on mujoco >= 3.12: all addresses are resolved once, at construction,
from the model.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Sequence, Tuple

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sb3_blocks.envs import scene
from sb3_blocks.envs.goals import BLOCK_SIZE
from sb3_blocks.envs.layout import BLOCK_OBS_DIM, goal_dim, observation_dim

#: MuJoCo steps per env step (timestep 0.002 s: 25 Hz control).
N_SUBSTEPS = 20
#: A gripper displacement of ``a[:3] = 1`` moves the mocap by this much (metres).
POSITION_SCALE = 0.05
#: Fixed gripper orientation (pointing down), as a unit quaternion.
GRIPPER_QUAT = np.array([1.0, 0.0, 1.0, 0.0]) / np.sqrt(2.0)
#: Initial slide joints of the robot base.
INITIAL_SLIDES = {"robot0:slide0": 0.405, "robot0:slide1": 0.48, "robot0:slide2": 0.0}
#: Where the gripper is moved at setup, relative to its rest pose (gripper_extra_height = 0.2).
GRIPPER_SETUP_OFFSET = np.array([-0.498, 0.005, -0.431 + 0.2])
#: Steps run at setup to let the arm reach its start pose.
SETUP_STEPS = 10

DEFAULT_CAMERA_CONFIG = {
    "distance": 1.0,
    "azimuth": 150.0,
    "elevation": -35.0,
    "lookat": np.array([1.3, 0.75, 0.45]),
}


def mat2euler(mat: np.ndarray) -> np.ndarray:
    """Euler angles ``(..., 3)`` of rotation matrices ``(..., 3, 3)`` for ``R = Rx(a) Ry(b) Rz(c)``
    (the convention of the Fetch environments' observations)."""
    r02, r12, r22 = mat[..., 0, 2], mat[..., 1, 2], mat[..., 2, 2]
    cos_b = np.hypot(r12, r22)
    regular = cos_b > 1e-12
    out = np.empty(mat.shape[:-1])
    out[..., 0] = np.where(regular, np.arctan2(-r12, r22), 0.0)
    out[..., 1] = np.arctan2(r02, cos_b)
    out[..., 2] = np.where(
        regular,
        np.arctan2(-mat[..., 0, 1], mat[..., 0, 0]),
        np.arctan2(mat[..., 1, 0], mat[..., 1, 1]),
    )
    return out


class FetchBlocksBaseEnv(gym.Env):
    """A Fetch arm over a table with ``n_scene_blocks`` free blocks.

    :param n_scene_blocks: blocks in the MuJoCo scene
    :param max_blocks: observation slots; ``None`` means no padding (``n_scene_blocks`` slots,
        no ``block_mask`` entry); otherwise ``>= n_scene_blocks`` and a ``block_mask`` is added
    :param render_mode: ``None``, ``"rgb_array"``, ``"depth_array"`` or ``"human"``
    :param width: width of rendered frames
    :param height: height of rendered frames
    :param camera_config: free-camera settings (distance, azimuth, elevation, lookat)
    """

    metadata: Dict[str, Any] = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 25}

    def __init__(
        self,
        n_scene_blocks: int,
        max_blocks: Optional[int] = None,
        render_mode: Optional[str] = None,
        width: int = 84,
        height: int = 84,
        camera_config: Optional[Dict[str, Any]] = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; valid values: None, " + ", ".join(self.metadata["render_modes"])
            )
        self.n_scene_blocks = n_scene_blocks
        self.n_slots = n_scene_blocks if max_blocks is None else max_blocks
        self.padded = max_blocks is not None
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self._camera_config = dict(DEFAULT_CAMERA_CONFIG if camera_config is None else camera_config)
        self.model = scene.build_model(n_scene_blocks)
        self.data = mujoco.MjData(self.model)
        self.model.vis.global_.offwidth = max(self.width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(self.height, self.model.vis.global_.offheight)
        self._resolve_addresses()
        self._setup_robot()
        self.n_active = n_scene_blocks
        self.goal = np.zeros((n_scene_blocks, 3))
        self._renderer: Any = None
        self._render_data: Optional[mujoco.MjData] = None

        goals = goal_dim(self.n_slots)
        obs_spaces: Dict[str, spaces.Space] = {
            "observation": spaces.Box(-np.inf, np.inf, (observation_dim(self.n_slots),), np.float64),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (goals,), np.float64),
            "desired_goal": spaces.Box(-np.inf, np.inf, (goals,), np.float64),
        }
        if self.padded:
            obs_spaces["block_mask"] = spaces.Box(0.0, 1.0, (self.n_slots,), np.float64)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)

    # ------------------------------------------------------------------ setup
    def _resolve_addresses(self) -> None:
        m = self.model
        n = self.n_scene_blocks
        self._grip_site = m.site("robot0:grip").id
        self._gripper_body = m.body("robot0:gripper_link").id
        self._mocap = m.body_mocapid[m.body("robot0:mocap").id]
        fingers = [m.joint(f"robot0:{side}_gripper_finger_joint") for side in ("r", "l")]
        self._finger_qpos = np.array([j.qposadr[0] for j in fingers])
        self._finger_dof = np.array([j.dofadr[0] for j in fingers])
        actuators = [m.actuator(f"robot0:{side}_gripper_finger_joint") for side in ("l", "r")]
        self._finger_act = np.array([a.id for a in actuators])
        self._finger_act_qpos = np.array([m.jnt_qposadr[m.actuator_trnid[a.id, 0]] for a in actuators])
        self._ctrl_low = m.actuator_ctrlrange[self._finger_act, 0].copy()
        self._ctrl_high = m.actuator_ctrlrange[self._finger_act, 1].copy()
        joints = [m.joint(f"object{i}:joint") for i in range(n)]
        qadr = np.array([j.qposadr[0] for j in joints], dtype=int)
        dadr = np.array([j.dofadr[0] for j in joints], dtype=int)
        self._block_qpos = qadr[:, None] + np.arange(7)  # (n, 7): position, quaternion
        self._block_lin = dadr[:, None] + np.arange(3)  # world-frame linear velocity
        self._block_ang = dadr[:, None] + np.arange(3, 6)  # body-frame angular velocity
        self._block_site = np.array([m.site(f"object{i}").id for i in range(n)])
        self._block_body = np.array([m.body(f"object{i}").id for i in range(n)])
        self._block_geom = np.array([m.geom(f"object{i}").id for i in range(n)])
        # A bit per finger (right 1, left 2) for each finger geom, and the slot of each block
        # geom: a block whose contacts set both bits is held.
        self._finger_bit = {
            int(geom): bit
            for bit, side in ((1, "r"), (2, "l"))
            for geom in np.flatnonzero(m.geom_bodyid == m.body(f"robot0:{side}_gripper_finger_link").id)
        }
        self._block_slot = {int(geom): i for i, geom in enumerate(self._block_geom)}
        self._target_site = np.array([m.site(f"target{i}").id for i in range(n)])
        self._geom_rgba = m.geom_rgba[self._block_geom].copy()
        self._site_rgba = m.site_rgba[self._target_site].copy()
        self._contype = m.geom_contype[self._block_geom].copy()
        self._conaffinity = m.geom_conaffinity[self._block_geom].copy()
        self._dt = N_SUBSTEPS * m.opt.timestep
        self._jacp = np.zeros((3, m.nv))

    def _setup_robot(self) -> None:
        """Move the arm to its start pose, let it settle, and record the initial state."""
        m, d = self.model, self.data
        for name, value in INITIAL_SLIDES.items():
            d.qpos[m.joint(name).qposadr[0]] = value
        for i in range(self.n_scene_blocks):
            d.qpos[self._block_qpos[i]] = (1.25, 0.53, 0.4 + 0.06 * i, 1.0, 0.0, 0.0, 0.0)
        # Weld the gripper onto the mocap body with no offset.
        for i in range(m.neq):
            if m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                m.eq_data[i, :3] = 0.0  # anchor
                m.eq_data[i, 3:6] = 0.0  # relative position
                m.eq_data[i, 6:10] = (1.0, 0.0, 0.0, 0.0)  # relative orientation
        mujoco.mj_forward(m, d)
        d.mocap_pos[self._mocap] = d.site_xpos[self._grip_site] + GRIPPER_SETUP_OFFSET
        d.mocap_quat[self._mocap] = GRIPPER_QUAT
        mujoco.mj_step(m, d, nstep=N_SUBSTEPS * SETUP_STEPS)
        self.initial_gripper_xpos = d.site_xpos[self._grip_site].copy()
        self.height_offset = float(d.site_xpos[self._block_site[0], 2])
        self._initial = (d.time, d.qpos.copy(), d.qvel.copy(), d.mocap_pos.copy(), d.mocap_quat.copy(), d.ctrl.copy())

    # --------------------------------------------------------------- stepping
    def _validate_action(self, action: Any) -> np.ndarray:
        try:
            action = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"action must be a numeric array of shape (4,), got {action!r}") from error
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,) (dx, dy, dz, gripper), got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite (no NaN or inf), got {action}")
        return np.clip(action, -1.0, 1.0)

    def _set_action(self, action: np.ndarray) -> None:
        """``a[:3] * 0.05`` moves the mocap from the gripper's current pose; ``a[3]`` is added
        to both fingers' positions as their position targets (clipped to the actuator range)."""
        d = self.data
        d.mocap_pos[self._mocap] = d.xpos[self._gripper_body] + POSITION_SCALE * action[:3]
        d.mocap_quat[self._mocap] = GRIPPER_QUAT
        target = d.qpos[self._finger_act_qpos] + action[3]
        d.ctrl[self._finger_act] = np.clip(target, self._ctrl_low, self._ctrl_high)

    def _simulate(self) -> None:
        mujoco.mj_step(self.model, self.data, nstep=N_SUBSTEPS)
        if self.n_active < self.n_scene_blocks:  # hold parked blocks in place
            self.data.qpos[self._parked_qpos] = self._parked_pose
            self.data.qvel[self._parked_dof] = 0.0

    # ------------------------------------------------------------ observation
    def _get_obs(self) -> Dict[str, np.ndarray]:
        d, n, dt = self.data, self.n_active, self._dt
        grip_pos = d.site_xpos[self._grip_site].copy()
        mujoco.mj_jacSite(self.model, d, self._jacp, None, self._grip_site)
        grip_velp = (self._jacp @ d.qvel) * dt
        robot = np.concatenate([grip_pos, d.qpos[self._finger_qpos], grip_velp, d.qvel[self._finger_dof] * dt])

        sites = self._block_site[:n]
        pos = d.site_xpos[sites]
        rot = d.xmat[self._block_body[:n]].reshape(n, 3, 3)
        euler = mat2euler(d.site_xmat[sites].reshape(n, 3, 3))
        velp = d.qvel[self._block_lin[:n]] * dt - grip_velp
        velr = np.einsum("nij,nj->ni", rot, d.qvel[self._block_ang[:n]]) * dt
        blocks = np.zeros((self.n_slots, BLOCK_OBS_DIM))
        blocks[:n] = np.concatenate([pos, pos - grip_pos, euler, velp, velr], axis=1)

        achieved = np.zeros((self.n_slots + 1, 3))
        achieved[:n] = pos
        achieved[-1] = grip_pos
        desired = np.zeros((self.n_slots + 1, 3))
        desired[:n] = self.goal[:n]
        obs = {
            "observation": np.concatenate([robot, blocks.ravel()]),
            "achieved_goal": achieved.ravel(),
            "desired_goal": desired.ravel(),
        }
        if self.padded:
            mask = np.zeros(self.n_slots)
            mask[:n] = 1.0
            obs["block_mask"] = mask
        return obs

    # ------------------------------------------------------------------ reset
    def _restore_initial_state(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.time, qpos, qvel, mocap_pos, mocap_quat, ctrl = self._initial
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.mocap_pos[:] = mocap_pos
        d.mocap_quat[:] = mocap_quat
        d.ctrl[:] = ctrl

    def _activate_blocks(self, n_active: int) -> None:
        """Use the first ``n_active`` blocks; the others are parked out of the scene: no
        contacts, invisible, held still, and absent from the observation (padding)."""
        m = self.model
        self.n_active = n_active
        active = np.arange(self.n_scene_blocks) < n_active
        m.geom_contype[self._block_geom] = np.where(active, self._contype, 0)
        m.geom_conaffinity[self._block_geom] = np.where(active, self._conaffinity, 0)
        m.geom_rgba[self._block_geom] = np.where(active[:, None], self._geom_rgba, 0.0)
        m.site_rgba[self._target_site] = np.where(active[:, None], self._site_rgba, 0.0)
        parked = np.flatnonzero(~active)
        self._parked_qpos = self._block_qpos[parked]
        self._parked_dof = np.concatenate([self._block_lin[parked], self._block_ang[parked]], axis=1)
        self._parked_pose = np.zeros((len(parked), 7))
        self._parked_pose[:, 1] = -1.0 - 0.1 * parked
        self._parked_pose[:, 2] = -1.0
        self._parked_pose[:, 3] = 1.0
        self.data.qpos[self._parked_qpos] = self._parked_pose
        self.data.qvel[self._parked_dof] = 0.0

    def set_block_poses(self, positions: np.ndarray, indices: Optional[Sequence[int]] = None) -> None:
        """Place blocks at ``positions`` ``(k, 3)`` with identity orientation and zero velocity."""
        idx = np.arange(len(positions)) if indices is None else np.asarray(indices, dtype=int)
        if len(idx) == 0:
            return
        qpos = np.zeros((len(idx), 7))
        qpos[:, :3] = positions
        qpos[:, 3] = 1.0
        self.data.qpos[self._block_qpos[idx]] = qpos
        self.data.qvel[self._block_lin[idx]] = 0.0
        self.data.qvel[self._block_ang[idx]] = 0.0

    def grasp_block(self, index: int, opening: float = 0.0255) -> None:
        """Put block ``index`` between the open fingers, at the gripper's start position
        (call during reset, while the robot is in its initial state)."""
        self.set_block_poses(self.initial_gripper_xpos[None], [index])
        self.data.qpos[self._finger_qpos] = opening
        self.data.ctrl[self._finger_act] = 0.0

    def move_gripper(self, target: np.ndarray, settle_steps: int = 5) -> None:
        """Drive the gripper (its grip site) to ``target`` with the fingers open: first
        horizontally at its current height, then vertically, ``settle_steps`` env steps of
        physics each (call during reset; blocks below the path are not disturbed as long as
        the path stays above them or the fingers straddle them)."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        offset = d.xpos[self._gripper_body] - d.site_xpos[self._grip_site]
        d.ctrl[self._finger_act] = self._ctrl_high
        for waypoint in (np.r_[target[:2], d.site_xpos[self._grip_site, 2]], np.asarray(target, dtype=float)):
            d.mocap_pos[self._mocap] = waypoint + offset
            d.mocap_quat[self._mocap] = GRIPPER_QUAT
            mujoco.mj_step(m, d, nstep=N_SUBSTEPS * settle_steps)

    def grasp_block_in_place(self, index: int, clearance: float = 0.05, settle_steps: int = 5) -> None:
        """Close the fingers on block ``index`` where it rests (on the table or on a tower):
        the open gripper rises until its grip site is ``clearance`` above the block's centre
        plus half a block, moves over the block, descends to its centre and closes, so that
        no other block is touched on the way (call during reset).

        :param index: the block to grasp
        :param clearance: height of the path over the block, above its top face (metres)
        :param settle_steps: env steps of physics for the fingers to close
        """
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        block = d.site_xpos[self._block_site[index]].copy()
        grip = d.site_xpos[self._grip_site].copy()
        safe_z = max(float(grip[2]), float(block[2]) + 0.5 * BLOCK_SIZE + clearance)
        for waypoint in (np.r_[grip[:2], safe_z], np.r_[block[:2], safe_z], block):
            self.move_gripper(waypoint, settle_steps)
        d.ctrl[self._finger_act] = 0.0
        mujoco.mj_step(m, d, nstep=N_SUBSTEPS * settle_steps)

    # -------------------------------------------------------------- rendering
    def _render_callback(self) -> None:
        """Move the goal markers to the goals (hidden markers stay transparent)."""
        self.model.site_pos[self._target_site[: self.n_active]] = self.goal[: self.n_active]
        # Draw from a copy: mj_forward on the simulation's own data changes solver state that
        # the next mj_step reads, so a rendered episode would differ from an unrendered one.
        if self._render_data is None:
            self._render_data = mujoco.MjData(self.model)
        mujoco.mj_copyData(self._render_data, self.model, self.data)
        mujoco.mj_forward(self.model, self._render_data)

    def render(self) -> Optional[np.ndarray]:
        """A frame (``rgb_array``: ``(height, width, 3)`` uint8) or a window (``human``).

        Headless machines: set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing mujoco."""
        if self.render_mode is None:
            return None
        self._render_callback()
        if self._renderer is None:
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self._renderer = MujocoRenderer(
                self.model, self._render_data, self._camera_config, width=self.width, height=self.height
            )
        return self._renderer.render(self.render_mode)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    @property
    def dt(self) -> float:
        """Seconds of simulated time per env step (0.04)."""
        return self._dt

    def block_positions(self) -> np.ndarray:
        """Current centres of the active blocks, ``(n_active, 3)``."""
        return self.data.site_xpos[self._block_site[: self.n_active]].copy()

    def held_blocks(self) -> np.ndarray:
        """Which block slots the gripper holds, ``(n_slots,)`` float (1.0 or 0.0): an active
        block is held when MuJoCo reports a contact of its geom with both fingers (one finger
        alone pushes; it does not hold).  Padded slots are 0."""
        touched = [0] * self.n_active  # finger bits per active block
        for first, second in self.data.contact.geom.tolist():  # one row per active contact
            bit, slot = self._finger_bit.get(first), self._block_slot.get(second)
            if bit is None:
                bit, slot = self._finger_bit.get(second), self._block_slot.get(first)
            if bit is not None and slot is not None and slot < self.n_active:
                touched[slot] |= bit
        held = np.zeros(self.n_slots)
        held[: self.n_active] = [bits == 3 for bits in touched]
        return held

    def physics_state(self) -> Tuple[np.ndarray, np.ndarray]:
        """Copies of ``qpos`` and ``qvel`` (for tests and debugging)."""
        return self.data.qpos.copy(), self.data.qvel.copy()
