"""grasplib author: autograsp on analytic shapes (contacts, penetration, determinism, approach sensitivity)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from grasplib.author import AuthorError, author_grasp, hand_orientation, write_authored_capture
from grasplib.params import DEFAULT
from grasplib.proximity import SurfaceQuery


@pytest.fixture(scope="module")
def cylinder():
    # a 6.6 cm bottle-sized cylinder, axis +z
    return trimesh.creation.cylinder(radius=0.033, height=0.16, sections=64)


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=3, radius=0.0485)


C20, S20 = np.cos(np.radians(20)), np.sin(np.radians(20))


@pytest.fixture(scope="module")
def cylinder_grasp(hand, cylinder):
    return author_grasp(hand, cylinder, (0, 0, 0), (-1, 0, 0), (0, C20, S20), "power_cylinder", aim="knuckles")


@pytest.fixture(scope="module")
def sphere_grasp(hand, sphere):
    return author_grasp(hand, sphere, (0, 0, 0), (0, 0, -1), (0, 1, 0), "power_sphere")


def _skin_depth(hand, mesh, q, wrist):
    d = hand.definition
    d["skin"] = {"spacing": DEFAULT.author_skin_spacing}
    from grasplib.hand import HandModel

    pts = HandModel.from_definition(d).skin(q, wrist)[0]
    return float(max(0.0, -SurfaceQuery(mesh).signed_distance(pts).min()))


def test_hand_orientation_is_rotation_with_palm_along_approach():
    R = hand_orientation((0, 0, -2), (0.3, 1, 0.5))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(R[:, 2], [0, 0, -1])
    assert R[:, 1] @ [0, 0, 1] == pytest.approx(0, abs=1e-12)
    with pytest.raises(AuthorError):
        hand_orientation((0, 0, 1), (0, 0, 2))


@pytest.mark.parametrize("which", ["cylinder", "sphere"])
def test_grasp_has_four_contacts_and_no_penetration(request, hand, which):
    mesh = request.getfixturevalue(which)
    q, wrist, report = request.getfixturevalue(f"{which}_grasp")
    assert report.n_contacts >= 4, report.to_dict()
    # contacts on at least two digits: an opposing grasp, not one finger resting on the object
    assert len({s.split("_")[0] for s in report.contact_sites}) >= 2
    assert report.max_penetration <= DEFAULT.author_penetration_tol + 1e-4
    assert _skin_depth(hand, mesh, q, wrist) <= DEFAULT.author_penetration_tol + 1e-4
    assert hand.within_limits(q).all()
    assert np.allclose(wrist[:3, :3] @ wrist[:3, :3].T, np.eye(3), atol=1e-9)


def test_fingers_flex_when_wrapping(cylinder_grasp, hand):
    q, _, _ = cylinder_grasp
    for f in ("index", "middle", "ring", "little"):
        flex = q[hand.dof_index(f"{f}_mcp_flex")] + q[hand.dof_index(f"{f}_pip_flex")]
        assert flex > np.radians(30), f


def test_deterministic(hand, sphere, sphere_grasp):
    q2, w2, r2 = author_grasp(hand, sphere, (0, 0, 0), (0, 0, -1), (0, 1, 0), "power_sphere")
    q1, w1, r1 = sphere_grasp
    assert np.array_equal(q1, q2) and np.array_equal(w1, w2)
    assert r1.contact_sites == r2.contact_sites


def test_other_approach_gives_other_grasp(hand, sphere, sphere_grasp):
    q2, w2, _ = author_grasp(hand, sphere, (0, 0, 0), (1, 0, 0), (0, 0, 1), "power_sphere")
    q1, w1, _ = sphere_grasp
    assert not np.allclose(w1, w2)
    assert np.allclose(w2[:3, 2], [1, 0, 0]) and np.allclose(w1[:3, 2], [0, 0, -1])


def test_missing_the_object_is_an_error(hand, sphere):
    with pytest.raises(AuthorError, match="never reaches"):
        author_grasp(hand, sphere, (0.5, 0, 0), (0, 0, -1), (0, 1, 0), "power_sphere")
    with pytest.raises(AuthorError, match="unknown posture"):
        author_grasp(hand, sphere, (0, 0, 0), (0, 0, -1), (0, 1, 0), "fist")


def test_capture_round_trip(tmp_path, hand, sphere_grasp):
    from ingest.capture import read_capture_json

    q, wrist, _ = sphere_grasp
    path = write_authored_capture(tmp_path / "g.json", hand, q, wrist, date="2026-01-01")
    doc = json.loads(path.read_text())
    assert doc["format"] == "grasplib-capture" and doc["capture_system"] == "grasplib-author"
    cap = read_capture_json(path)
    q_back = cap.joint_vector(hand.dof_names, 0)
    assert np.allclose(q_back, q, atol=1e-6)
    assert np.allclose(cap.wrist[0], wrist, atol=1e-6)


def test_cli_author(tmp_path, sphere):
    from grasplib.cli import main

    mesh = tmp_path / "ball.obj"
    sphere.export(mesh)
    out = tmp_path / "cap.json"
    rc = main(["author", "--mesh", str(mesh), "--units", "m", "--approach", "0,0,-1", "--finger", "0,1,0",
               "--posture", "power_sphere", "--out", str(out), "--date", "2026-01-01"])
    assert rc == 0 and out.is_file()


def test_ingest_problem_is_ingests_own_rule(hand, sphere, sphere_grasp):
    import dataclasses

    from grasplib.author.writer import _rounded, ingest_problem

    q, wrist, report = sphere_grasp
    surface = SurfaceQuery(sphere)
    assert ingest_problem(hand, *_rounded(hand, q, wrist), report, surface) == ""
    two = dataclasses.replace(report, contact_sites=list(report.contact_sites[:2]))
    assert ingest_problem(hand, q, wrist, two, surface) == "sites"
    # three sites of one straight finger touch a plane along a line: ingest finds no alignment triangle
    plane = trimesh.creation.box((0.3, 0.3, 0.02))
    R = hand_orientation((0, 0, -1), (0, 1, 0))
    W = np.eye(4)
    W[:3, :3] = R
    W[:3, 3] = (0, -0.05, 0.03)
    line = dataclasses.replace(report, contact_sites=["index_proximal_1", "index_middle_1", "index_distal_1"])
    assert ingest_problem(hand, np.zeros(hand.n_dof), W, line, SurfaceQuery(plane)) == "triangle"
