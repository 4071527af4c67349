"""The embodiment: a Panda-hand-sized parallel-jaw gripper on a Cartesian mount.

Everything that knows about the robot lives here (its MJCF, how a LIBERO action becomes actuator
targets, and how proprioception is read), so a full 7-DoF Panda arm can replace it later behind the
same three functions: `mjcf()`, `action_to_ctrl()`, `proprio()`.

Frame: table frame, table top at z = 0, the robot stands at -x looking along +x (as in LIBERO).
Mount joints: slide x, slide y, slide z, hinge yaw (about z); two finger slides that close along
the hand's local x axis. The grip point (site `grip`) is between the fingertips.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# LIBERO / robosuite OSC_POSE delta scaling.
POS_SCALE = 0.05  # metres per unit action
ROT_SCALE = 0.5  # radians per unit action
FINGER_OPEN = 0.04  # metres from the centre per finger (8 cm max opening, Panda hand)
FINGER_HALF = (0.008, 0.011, 0.025)  # finger box half sizes (closing axis, width, length)
FINGER_TIP_BELOW_GRIP = 0.01  # fingertips reach 1 cm below the grip point
HOME = (-0.2, 0.0, 0.30, 0.0)  # x, y, z, yaw at reset
WORKSPACE = ((-0.5, 0.4), (-0.5, 0.5), (0.008, 0.55), (-np.pi, np.pi))
MOUNT_JOINTS = ("mount_x", "mount_y", "mount_z", "mount_yaw")
FINGER_JOINTS = ("finger_l", "finger_r")
FINGER_GEOMS = ("finger_l_geom", "finger_r_geom")

# Contact filtering bits shared with the scene compiler.
BIT_FINGER = 1
BIT_OBJECT = 2
BIT_WORLD = 4


def mjcf() -> str:
    """The gripper's MJCF worldbody fragment and its actuators, as two strings joined by a marker."""
    fx, fy, fz = FINGER_HALF
    fz_c = fz - FINGER_TIP_BELOW_GRIP  # finger centre above the grip point
    (x0, x1), (y0, y1), (z0, z1), (w0, w1) = WORKSPACE
    body = f"""
    <body name="mount" pos="0 0 0" gravcomp="1">
      <joint name="mount_x" type="slide" axis="1 0 0" range="{x0} {x1}" damping="5" armature="0.1"/>
      <joint name="mount_y" type="slide" axis="0 1 0" range="{y0} {y1}" damping="5" armature="0.1"/>
      <joint name="mount_z" type="slide" axis="0 0 1" range="{z0} {z1}" damping="5" armature="0.1"/>
      <joint name="mount_yaw" type="hinge" axis="0 0 1" range="{w0} {w1}" damping="0.5" armature="0.01"/>
      <inertial pos="0 0 0.06" mass="0.8" diaginertia="0.002 0.002 0.002"/>
      <site name="grip" pos="0 0 0" size="0.005" rgba="1 0 0 1"/>
      <geom name="palm" type="box" pos="0 0 {fz_c + fz + 0.02}" size="0.02 0.09 0.02"
            contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1" mass="0"/>
      <body name="finger_l_body" pos="0 0 {fz_c}" gravcomp="1">
        <joint name="finger_l" type="slide" axis="-1 0 0" range="0 {FINGER_OPEN}" damping="2" armature="0.01"/>
        <geom name="finger_l_geom" type="box" pos="{-fx} 0 0" size="{fx} {fy} {fz}" mass="0.05"
              contype="{BIT_FINGER}" conaffinity="0" friction="1.5 0.01 0.001" rgba="0.2 0.2 0.2 1"
              solref="0.01 1" solimp="0.95 0.99 0.001"/>
      </body>
      <body name="finger_r_body" pos="0 0 {fz_c}" gravcomp="1">
        <joint name="finger_r" type="slide" axis="1 0 0" range="0 {FINGER_OPEN}" damping="2" armature="0.01"/>
        <geom name="finger_r_geom" type="box" pos="{fx} 0 0" size="{fx} {fy} {fz}" mass="0.05"
              contype="{BIT_FINGER}" conaffinity="0" friction="1.5 0.01 0.001" rgba="0.2 0.2 0.2 1"
              solref="0.01 1" solimp="0.95 0.99 0.001"/>
      </body>
    </body>"""
    actuators = f"""
    <position name="act_x" joint="mount_x" kp="3000" kv="150" ctrlrange="{x0} {x1}"/>
    <position name="act_y" joint="mount_y" kp="3000" kv="150" ctrlrange="{y0} {y1}"/>
    <position name="act_z" joint="mount_z" kp="3000" kv="150" ctrlrange="{z0} {z1}"/>
    <position name="act_yaw" joint="mount_yaw" kp="60" kv="3" ctrlrange="{w0} {w1}"/>
    <position name="act_finger_l" joint="finger_l" kp="400" kv="10" ctrlrange="0 {FINGER_OPEN}" forcerange="-15 15"/>
    <position name="act_finger_r" joint="finger_r" kp="400" kv="10" ctrlrange="0 {FINGER_OPEN}" forcerange="-15 15"/>"""
    return body, actuators


def home_qpos() -> np.ndarray:
    """qpos of the gripper's 6 joints at reset (mount x, y, z, yaw, fingers open)."""
    return np.array([*HOME, FINGER_OPEN, FINGER_OPEN], dtype=np.float32)


def action_to_ctrl(qpos_gripper: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    """Maps a LIBERO 7-D delta end-effector action to the 6 actuator targets.

    Args:
      qpos_gripper: f32[6] current mount x, y, z, yaw and the two finger positions.
      action: f32[7] in [-1, 1]: dx, dy, dz, droll, dpitch, dyaw, gripper (-1 open, +1 close).
        Roll and pitch are not executed by this embodiment.

    Returns:
      f32[6] position targets, clipped to the workspace.
    """
    lo = jnp.array([w[0] for w in WORKSPACE], jnp.float32)
    hi = jnp.array([w[1] for w in WORKSPACE], jnp.float32)
    delta = jnp.concatenate([action[:3] * POS_SCALE, action[5:6] * ROT_SCALE])
    mount = jnp.clip(qpos_gripper[:4] + delta, lo, hi)
    finger = FINGER_OPEN * 0.5 * (1.0 - action[6])
    return jnp.concatenate([mount, jnp.stack([finger, finger])])


def opening(qpos_gripper: jnp.ndarray) -> jnp.ndarray:
    """The fingers' opening in [0, 1] (0 closed, 1 fully open) from the gripper's 6 qpos."""
    return (qpos_gripper[4] + qpos_gripper[5]) / (2 * FINGER_OPEN)


def proprio(qpos_gripper: jnp.ndarray) -> jnp.ndarray:
    """Proprioception f32[7]: grip position (3), axis-angle of the downward hand (3), opening in [0, 1]."""
    yaw = qpos_gripper[3]
    # R = Rz(yaw) @ Rx(pi): quaternion (0, cos(yaw/2), sin(yaw/2), 0) -> angle pi about that axis.
    axis_angle = jnp.pi * jnp.stack([jnp.cos(yaw / 2), jnp.sin(yaw / 2), jnp.zeros_like(yaw)])
    return jnp.concatenate([qpos_gripper[:3], axis_angle, opening(qpos_gripper)[None]])
