"""Shared helpers of the other-hands tests: the MyoHand MJCF written from the installed ``myo-sim`` package
(never copied into the repository), and a small synthetic MJCF hand exercising what MyoHand does not
(joint anchors off the body origin, ``ref`` offsets, a joint motor)."""
from __future__ import annotations

import warnings
from pathlib import Path

import pytest


def myohand_xml(folder: Path) -> Path:
    """Write MyoHand's MJCF (composed by myo-sim, meshes referenced in the installed package) into
    ``folder``; skip the test when mujoco or myo-sim is not installed."""
    pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'grasplib[hands]')")
    myo_sim = pytest.importorskip("myo_sim", reason="myo-sim is not installed (pip install 'grasplib[hands]')")
    try:
        from myo_sim.build.compose import write_spec_xml
    except ImportError as e:
        pytest.skip(f"this myo-sim has no MjSpec composition ({e})")
    path = folder / "myohand.xml"
    if not path.exists():
        with warnings.catch_warnings():  # myo-sim warns about its own empty attach prefix
            warnings.simplefilter("ignore")
            write_spec_xml(myo_sim.load_spec("myohand"), path)
    return path


#: two fingers and a thumb; anchors off the body origins, ref offsets, a two-hinge body, a motor
SYNTHETIC_HAND = """
<mujoco model="twofinger">
  <compiler angle="radian"/>
  <default><geom contype="1" conaffinity="1"/></default>
  <worldbody>
    <body name="arm" pos="0 0 0.3">
      <joint name="wrist" type="hinge" axis="0 1 0" range="-1 1"/>
      <body name="palm" pos="0 0 0.05" quat="0.9238795 0 0.3826834 0">
        <geom name="palm_geom" type="box" size="0.04 0.01 0.05" pos="0 0 0.02"/>
        <body name="f1a" pos="0.02 0 0.08" euler="0.1 0.2 0.3">
          <joint name="f1_flex" axis="1 0 0" pos="0 0 -0.005" range="-0.2 1.5" ref="0.3"/>
          <joint name="f1_abd" axis="0 1 0" pos="0 0 -0.005" range="-0.3 0.3"/>
          <geom name="f1a_geom" type="capsule" fromto="0 0 0 0 0 0.04" size="0.008"/>
          <body name="f1b" pos="0 0 0.045">
            <joint name="f1_pip" axis="1 0 0" pos="0 0.001 -0.002" range="0 1.6"/>
            <geom name="f1b_geom" type="capsule" fromto="0 0 0 0 0 0.03" size="0.007"/>
          </body>
        </body>
        <body name="f2a" pos="-0.02 0 0.08">
          <joint name="f2_flex" axis="1 0 0" range="-0.2 1.5"/>
          <geom name="f2a_geom" type="ellipsoid" size="0.008 0.009 0.022" pos="0 0 0.02"/>
          <body name="f2b" pos="0 0 0.045">
            <joint name="f2_pip" axis="1 0 0" range="0 1.6"/>
            <geom name="f2b_geom" type="capsule" fromto="0 0 0 0 0 0.03" size="0.007"/>
          </body>
        </body>
        <body name="t1" pos="0.04 0 0.0" euler="0 0.5 0">
          <joint name="t_cmc" axis="0 1 0" range="-0.5 1.0"/>
          <geom name="t1_geom" type="cylinder" size="0.009 0.02" pos="0 0 0.02"/>
          <site name="t1_site" pos="0.01 0 0.02"/>
          <body name="t2" pos="0 0 0.045">
            <joint name="t_ip" axis="0 1 0" range="-0.2 1.2"/>
            <geom name="t2_geom" type="sphere" size="0.009" pos="0 0 0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="f1_motor" joint="f1_flex" gear="2" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""
