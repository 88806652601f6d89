"""The MuJoCo hold test: a sphere held by opposing pads stays, a one-sided grasp drops it; deterministic."""
from __future__ import annotations

import builtins

import numpy as np
import pytest
import trimesh

pytest.importorskip("mujoco", reason="the hold test needs the optional extra 'sim' (mujoco)")
pytest.importorskip("vhacdx", reason="the hold test needs the optional extra 'sim' (vhacdx)")

from grasplib.evaluate.physics import SimulationError, _require_sim, hold_test_capsules
from grasplib.params import DEFAULT

R, r = 0.03, 0.008
#: the hold task's five force directions: up, and up tilted 20 degrees four ways
UP = np.array([[0, 0, 1.0], [0.342, 0, 0.940], [-0.342, 0, 0.940], [0, 0.342, 0.940], [0, -0.342, 0.940]])


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("GRASPLIB_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=3, radius=R)


def _pads(sides, gap=0.001):
    """Horizontal capsules (pads) touching the sphere's equator at x = ±(R + r + gap)."""
    a = np.array([[s * (R + r + gap), -0.01, 0.0] for s in sides])
    return a, a + [0.0, 0.02, 0.0], np.full(len(sides), r)


def test_opposing_pads_hold_a_sphere(sphere):
    a, b, rr = _pads([+1, -1])
    res = hold_test_capsules(a, b, rr, sphere, 0.1, UP, DEFAULT)
    assert res.success and res.held.all() and res.squeezed == 2
    assert res.translation_mm.max() < 5.0 and res.rotation_deg.max() < 5.0
    assert res.protocol["steps"] == DEFAULT.eval_sim_steps and res.n_hulls >= DEFAULT.eval_sim_hulls
    again = hold_test_capsules(a, b, rr, sphere, 0.1, UP, DEFAULT)
    assert np.array_equal(again.translation_mm, res.translation_mm)  # deterministic
    assert np.array_equal(again.rotation_deg, res.rotation_deg)


def test_one_sided_pad_drops_the_sphere(sphere):
    a, b, rr = _pads([+1])
    res = hold_test_capsules(a, b, rr, sphere, 0.1, UP, DEFAULT)
    assert not res.success and not res.held.any()
    assert res.translation_mm.min() > 100.0  # fell away, not a marginal slip


def test_frictionless_pads_drop_it(sphere):
    a, b, rr = _pads([+1, -1])
    res = hold_test_capsules(a, b, rr, sphere, 0.1, UP[:1], DEFAULT.replace(eval_friction=1e-3))
    assert not res.success


def test_missing_mujoco_is_one_clear_line(monkeypatch):
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "mujoco":
            raise ImportError("no mujoco", name="mujoco")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(SimulationError, match=r"optional extra 'sim'.*mujoco is not installed"):
        _require_sim()


def test_mass_is_required(sphere):
    a, b, rr = _pads([+1, -1])
    with pytest.raises(SimulationError, match="mass"):
        hold_test_capsules(a, b, rr, sphere, float("nan"), UP, DEFAULT)
