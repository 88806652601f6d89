"""grasplib.tasks: built-in tasks (A16-A17) and task files."""
from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest

from grasplib.params import DEFAULT
from grasplib.tasks import BUILTIN_TASKS, Task, TaskError, builtin_task, horizontal_axes, load_task


def test_hold_is_up_plus_four_tilted_directions():
    t = builtin_task("hold", mass=0.3)
    assert t.wrenches.shape == (5, 6)
    W = 0.3 * DEFAULT.gravity
    np.testing.assert_allclose(t.magnitudes, W)
    np.testing.assert_allclose(t.wrenches[:, 3:], 0.0)  # pure forces through the centre of mass
    np.testing.assert_allclose(t.wrenches[0, :3], [0, 0, W])
    up = np.array(DEFAULT.task_up)
    tilt = np.arccos(t.directions[1:, :3] @ up)
    np.testing.assert_allclose(tilt, DEFAULT.task_tilt)
    # the four tilted forces come in opposite pairs about two orthogonal horizontal axes
    horiz = t.directions[1:, :3] - np.outer(t.directions[1:, :3] @ up, up)
    np.testing.assert_allclose(horiz[0] + horiz[1], 0, atol=1e-12)
    np.testing.assert_allclose(horiz[2] + horiz[3], 0, atol=1e-12)
    assert abs(horiz[0] @ horiz[2]) < 1e-12


def test_hold_follows_task_up_and_tilt():
    p = DEFAULT.replace(task_up=(0.0, 1.0, 0.0), task_tilt=math.radians(10))
    t = builtin_task("hold", mass=1.0, params=p)
    np.testing.assert_allclose(t.directions[0, :3], [0, 1, 0])
    np.testing.assert_allclose(np.degrees(np.arccos(t.directions[1:, 1])), 10.0)


def test_unknown_mass_gives_one_newton_and_logs(caplog):
    with caplog.at_level(logging.INFO, logger="grasplib.tasks"):
        t = builtin_task("hold", mass=float("nan"))
    np.testing.assert_allclose(t.magnitudes, 1.0)
    assert "mass unknown" in caplog.text
    np.testing.assert_allclose(builtin_task("lift", None).magnitudes, 1.0)


def test_other_builtins():
    lift = builtin_task("lift", 2.0)
    np.testing.assert_allclose(lift.wrenches, [[0, 0, 2 * DEFAULT.gravity, 0, 0, 0]])
    pour = builtin_task("pour", 1.0, lever=0.1)
    assert pour.n == 7
    W = DEFAULT.gravity
    np.testing.assert_allclose(np.abs(pour.wrenches[5:, 3:]).max(axis=1), W * 0.1)
    np.testing.assert_allclose(pour.wrenches[5, 3:] + pour.wrenches[6, 3:], 0)
    anyt = builtin_task("any", 1.0)
    np.testing.assert_allclose(anyt.wrenches[:, :3].sum(axis=0), 0)
    assert set(BUILTIN_TASKS) == {"hold", "lift", "pour", "any"}
    with pytest.raises(TaskError, match="unknown built-in"):
        builtin_task("juggle", 1.0)
    with pytest.raises(TaskError, match="mass"):
        builtin_task("hold", -1.0)


def test_horizontal_axes_right_handed():
    for up in ([0, 0, 1], [1, 0, 0], [0.3, -0.2, 0.9]):
        h1, h2 = horizontal_axes(up)
        u = np.asarray(up) / np.linalg.norm(up)
        np.testing.assert_allclose(np.cross(h1, h2), u, atol=1e-12)
        assert abs(h1 @ u) < 1e-12


def test_task_validation_and_transforms():
    with pytest.raises(TaskError, match=r"\(t, 6\)"):
        Task("x", np.zeros((2, 3)))
    with pytest.raises(TaskError, match="zero"):
        Task("x", np.zeros((1, 6)))
    with pytest.raises(TaskError, match="non-finite"):
        Task("x", np.array([[np.nan, 0, 1, 0, 0, 0]]))
    t = Task("x", [0, 0, 2.0, 0, 1.0, 0])
    assert t.wrenches.shape == (1, 6)
    assert not t.wrenches.flags.writeable
    np.testing.assert_allclose(t.scaled(2).wrenches, 2 * t.wrenches)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(t.transformed(R).wrenches, [[0, 0, 2, -1, 0, 0]], atol=1e-15)


def test_load_task_toml_and_json_round_trip(tmp_path):
    p = tmp_path / "press.toml"
    p.write_text('name = "press"\ndescription = "push down"\nframe = "object, com"\n'
                 'force_units = "N"\ntorque_units = "N*mm"\n'
                 '[[wrenches]]\nforce = [0, 0, -5]\ntorque = [0, 0, 100]\n'
                 '[[wrenches]]\nforce = [0, 0, 3]\n')
    t = load_task(p)
    assert t.name == "press" and "object, com" in t.description
    np.testing.assert_allclose(t.wrenches, [[0, 0, -5, 0, 0, 0.1], [0, 0, 3, 0, 0, 0]])
    j = tmp_path / "press.json"
    j.write_text(json.dumps(t.to_dict()))
    np.testing.assert_allclose(load_task(j).wrenches, t.wrenches)


def test_load_task_weight_units(tmp_path):
    p = tmp_path / "w.json"
    p.write_text(json.dumps({"name": "w", "force_units": "weight", "torque_units": "weight*m",
                             "wrenches": [{"force": [0, 0, 1], "torque": [0.05, 0, 0]}]}))
    np.testing.assert_allclose(load_task(p, mass=2.0).wrenches, [[0, 0, 2 * 9.81, 2 * 9.81 * 0.05, 0, 0]])
    np.testing.assert_allclose(load_task(p).wrenches, [[0, 0, 1, 0.05, 0, 0]])


@pytest.mark.parametrize("body, match", [
    ('name = "x"\n', "wrenches"),
    ('name = "x"\nforce_units = "lbf"\n[[wrenches]]\nforce = [0, 0, 1]\n', "force_units"),
    ('name = "x"\n[[wrenches]]\nforce = [0, 1]\n', r"wrenches\[0\]\.force"),
    ('name = "x"\n[[wrenches]]\ntorque = [0, 0, 1]\n', "missing 'force'"),
    ('name = "x"\n[[wrenches]]\nforce = [0, 0, 0]\n', "zero"),
    ('name = "x"\ncolour = "red"\n[[wrenches]]\nforce = [0, 0, 1]\n', "unknown key"),
    ('name = \n', "not valid TOML"),
])
def test_load_task_errors_name_the_file(tmp_path, body, match):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(TaskError, match=match) as ei:
        load_task(p)
    assert str(p) in str(ei.value)


def test_load_task_missing_file_and_suffix(tmp_path):
    with pytest.raises(TaskError, match="cannot read"):
        load_task(tmp_path / "nope.toml")
    p = tmp_path / "t.yaml"
    p.write_text("x")
    with pytest.raises(TaskError, match=".toml or .json"):
        load_task(p)
