"""Rendering dataset grasps: per-grasp views, and non-finite coordinates no longer crash matplotlib."""
from __future__ import annotations

import importlib.util
import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh

from grasplib.hand import load_hand
from grasplib.render import render_grasp_png

ROOT = Path(__file__).resolve().parents[1]


def _render_module():
    spec = importlib.util.spec_from_file_location("render_grasps", ROOT / "datasets" / "render_grasps.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_views_follow_the_wrist():
    mod = _render_module()
    assert mod.view_from((0, 0, 1))[0] == pytest.approx(90.0)
    assert mod.view_from((0, 1, 0)) == pytest.approx((0.0, 90.0))
    R = np.eye(4)
    back, thumb, tips = mod.grasp_views(R)
    assert back[0] < 0  # from behind the palm (hand -z is object -z here)
    assert abs(thumb[1]) < 45  # from the radial side (+x)


def test_nonfinite_mesh_vertices_are_skipped(tmp_path, caplog):
    hand = load_hand()
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    v = np.asarray(box.vertices, np.float64).copy()
    v[0] = np.nan  # one bad vertex (a scan with a NaN) used to give "Axis limits cannot be NaN or Inf"
    with caplog.at_level(logging.WARNING, logger="grasplib.render"):
        out = render_grasp_png(tmp_path / "g.png", hand, hand.zero_pose, mesh=(v, box.faces), views=("front",))
    assert out.is_file() and out.stat().st_size > 0
    assert any("non-finite" in r.getMessage() for r in caplog.records)


def test_all_nonfinite_is_a_clear_error(tmp_path):
    hand = load_hand()
    wrist = np.full((4, 4), np.nan)
    with pytest.raises(ValueError, match="no finite coordinates"):
        render_grasp_png(tmp_path / "g.png", hand, hand.zero_pose, wrist=wrist, views=("front",))


def test_render_one_dataset_grasp(tmp_path):
    mod = _render_module()
    paths = mod.render_manifest(ROOT / "datasets" / "paper17" / "manifest.toml", tmp_path, only=["mug"])
    assert [p.name for p in paths] == ["mug.png"] and paths[0].stat().st_size > 0
