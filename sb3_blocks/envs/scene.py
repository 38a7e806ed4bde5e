"""MJCF of the Fetch robot, a table and N blocks.

The robot (``shared.xml``, ``robot.xml``, meshes and textures) comes from the assets that
gymnasium-robotics ships; the table, the blocks and the goal markers are generated here, so
any number of blocks gets a model without a hand-written XML file per N.
"""

from __future__ import annotations

import colorsys
import copy
import functools
import importlib.util
import os
from typing import List, Tuple

import mujoco

#: Table: box centre and half-size; its top is at z = 0.4.
TABLE_POS = (1.3, 0.75, 0.2)
TABLE_HALF_SIZE = (0.25, 0.35, 0.2)
#: Half edge of a block.
BLOCK_HALF_SIZE = 0.025
BLOCK_MASS = 2.0
#: Radius of the goal marker spheres.
TARGET_RADIUS = 0.02
#: Opacity of the goal markers.
TARGET_ALPHA = 0.3


def fetch_assets_dir() -> str:
    """The folder of gymnasium-robotics' Fetch assets (``shared.xml``, ``robot.xml``)."""
    # Located without importing gymnasium_robotics: its import registers ~100 unrelated envs.
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("gymnasium-robotics is required for the Fetch robot assets: pip install gymnasium-robotics")
    return os.path.join(list(spec.submodule_search_locations)[0], "envs", "assets")


def block_colours(n_blocks: int) -> List[Tuple[float, float, float]]:
    """``n_blocks`` distinct, saturated colours (hues spread by the golden ratio)."""
    colours = []
    for i in range(n_blocks):
        hue = (i * 0.618033988749895) % 1.0
        colours.append(colorsys.hsv_to_rgb(hue, 0.85, 0.9))
    return colours


def _rgba(rgb: Tuple[float, float, float], alpha: float) -> str:
    return " ".join(f"{c:.4f}" for c in rgb) + f" {alpha:g}"


def scene_xml(n_blocks: int) -> str:
    """The MJCF text of the scene with ``n_blocks`` blocks ``object{i}`` and goal sites ``target{i}``."""
    assets = fetch_assets_dir()
    fetch = os.path.join(assets, "fetch")
    blocks, targets = [], []
    s = BLOCK_HALF_SIZE
    for i, rgb in enumerate(block_colours(n_blocks)):
        blocks.append(
            f'    <body name="object{i}" pos="0 0 0">\n'
            f'      <joint name="object{i}:joint" type="free" damping="0.01"/>\n'
            f'      <geom name="object{i}" size="{s} {s} {s}" type="box" condim="3" mass="{BLOCK_MASS}" '
            f'rgba="{_rgba(rgb, 1.0)}"/>\n'
            f'      <site name="object{i}" pos="0 0 0" size="0.02 0.02 0.02" rgba="0 0 0 0" type="sphere"/>\n'
            f"    </body>"
        )
        targets.append(
            f'    <site name="target{i}" pos="0 0 -1" size="{TARGET_RADIUS}" rgba="{_rgba(rgb, TARGET_ALPHA)}" '
            f'type="sphere"/>'
        )
    table_pos = " ".join(map(str, TABLE_POS))
    table_size = " ".join(map(str, TABLE_HALF_SIZE))
    return f"""<mujoco model="fetch_block_construction_{n_blocks}">
  <compiler angle="radian" meshdir="{os.path.join(assets, "stls", "fetch")}"
            texturedir="{os.path.join(assets, "textures")}"/>
  <option timestep="0.002">
    <flag warmstart="enable"/>
  </option>
  <include file="{os.path.join(fetch, "shared.xml")}"/>
  <worldbody>
    <geom name="floor0" pos="0.8 0.75 0" size="0.85 0.7 1" type="plane" condim="3" material="floor_mat"/>
{chr(10).join(targets)}
    <include file="{os.path.join(fetch, "robot.xml")}"/>
    <body name="table0" pos="{table_pos}">
      <geom name="table0" size="{table_size}" type="box" mass="2000" material="table_mat"/>
    </body>
{chr(10).join(blocks)}
    <light directional="true" ambient="0.2 0.2 0.2" diffuse="0.8 0.8 0.8" specular="0.3 0.3 0.3"
           castshadow="false" pos="0 0 4" dir="0 0 -1" name="light0"/>
  </worldbody>
  <actuator>
    <position name="robot0:l_gripper_finger_joint" joint="robot0:l_gripper_finger_joint"
              ctrllimited="true" ctrlrange="0 0.2" kp="30000" user="1"/>
    <position name="robot0:r_gripper_finger_joint" joint="robot0:r_gripper_finger_joint"
              ctrllimited="true" ctrlrange="0 0.2" kp="30000" user="1"/>
  </actuator>
</mujoco>
"""


@functools.cache
def _compiled(n_blocks: int) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(scene_xml(n_blocks))


def build_model(n_blocks: int) -> mujoco.MjModel:
    """A fresh compiled model of the scene (compilation is cached per N; each call returns
    its own copy, so an env may modify its model freely)."""
    return copy.deepcopy(_compiled(n_blocks))
