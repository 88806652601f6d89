"""grasplib author: the thumb opposes the fingers (cylinder wrap, ball, slab held at its edge)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from grasplib.author import POSTURES, author_grasp
from grasplib.params import DEFAULT
from grasplib.proximity import CompoundDistance

C20, S20 = np.cos(np.radians(20)), np.sin(np.radians(20))


@pytest.fixture(scope="module")
def bottle():
    # a coke-bottle-sized cylinder (6.6 cm), axis +z: the thinnest power-wrap case of the datasets
    return trimesh.creation.cylinder(radius=0.033, height=0.16, sections=64)


@pytest.fixture(scope="module")
def slab():
    # a book-like slab 20 x 24 x 3 cm, faces +-z
    return trimesh.creation.box(extents=(0.20, 0.24, 0.03))


@pytest.fixture(scope="module")
def bottle_grasp(hand, bottle):
    return author_grasp(hand, bottle, (0, 0, 0), (-1, 0, 0), (0, C20, S20), "power_cylinder", aim="knuckles")


@pytest.fixture(scope="module")
def slab_grasp(hand, slab):
    # palm against the -y edge, fingers pointing down and hooking under, thumb over the top
    return author_grasp(hand, slab, (0, -0.12, -0.02), (0, 1, 0), (0, 0, -1), "flat", aim="knuckles")


def _pads(names):
    return [n for n in names if n.startswith(("thumb_proximal", "thumb_distal"))]


def _normals(hand, mesh, q, wrist, names):
    from grasplib.proximity import SurfaceQuery

    pos = hand.sites(q, wrist)[0][hand.site_indices(names)]
    return pos, SurfaceQuery(mesh).closest(pos)[3]


def test_thumb_pad_touches_the_bottle_opposite_the_fingers(hand, bottle, bottle_grasp):
    q, wrist, report = bottle_grasp
    pads = _pads(report.contact_sites)
    assert pads, report.to_dict()
    fingers = [n for n in report.contact_sites if n.split("_")[0] in ("index", "middle", "ring", "little")]
    p_t, n_t = _normals(hand, bottle, q, wrist, pads)
    p_f, n_f = _normals(hand, bottle, q, wrist, fingers)
    # opposition: the thumb pushes (along -normal) toward the fingers' side of the bottle
    push = -n_t.mean(axis=0)
    to_f = p_f.mean(axis=0) - p_t.mean(axis=0)
    assert push @ to_f / np.linalg.norm(to_f) > 0.3
    assert report.max_penetration <= DEFAULT.author_penetration_tol + 1e-4
    assert hand.within_limits(q).all()


def test_slab_thumb_on_top_fingers_beneath(hand, slab, slab_grasp):
    q, wrist, report = slab_grasp
    pads = _pads(report.contact_sites)
    assert pads, report.to_dict()
    _, n_t = _normals(hand, slab, q, wrist, pads)
    assert np.all(n_t[:, 2] > 0.9)  # the thumb is on the top face (outward normal +z)
    fingers = [n for n in report.contact_sites if n.split("_")[0] in ("index", "middle", "ring", "little")]
    _, n_f = _normals(hand, slab, q, wrist, fingers)
    assert np.sum(n_f[:, 2] < -0.9) >= 2  # at least two finger sites under the bottom face
    assert report.max_penetration <= DEFAULT.author_penetration_tol + 1e-4


def test_posture_thumb_mode_skips_the_search(hand, bottle, bottle_grasp):
    plain = dataclasses.replace(POSTURES["power_cylinder"], thumb="posture")
    q1, w1, _ = author_grasp(hand, bottle, (0, 0, 0), (-1, 0, 0), (0, C20, S20), plain, aim="knuckles")
    q0, w0, _ = bottle_grasp
    thumb = [hand.dof_index(n) for n in hand.dof_names if n.startswith("thumb")]
    assert not np.allclose(q1[thumb], q0[thumb])  # the searched thumb differs from the posture's closing
    # the posture's closing moves the CMC along its rates from the preshape: adduction never passes the preshape
    k = hand.dof_index("thumb_cmc_add")
    pre = np.radians(POSTURES["power_cylinder"].preshape["thumb_cmc_add"])
    assert q1[k] <= pre + 1e-9


def test_bottle_grasp_holds_with_the_tendons(hand, bottle, bottle_grasp):
    """The opposed thumb makes the bottle grasp able to resist the hold task (Q > 0)."""
    from grasplib.quality import grasp_quality
    from grasplib.tasks import builtin_task

    q, wrist, report = bottle_grasp
    idx = hand.site_indices(report.contact_sites)
    pos = hand.sites(q, wrist)[0][idx]
    from grasplib.proximity import SurfaceQuery

    _, _, _, nrm = SurfaceQuery(bottle).closest(pos)
    J = hand.site_jacobian(q, wrist, idx)
    res = grasp_quality(pos, nrm, J, hand.tendons, builtin_task("hold", 0.5, DEFAULT), DEFAULT,
                        com=np.zeros(3), is_palm=np.asarray(hand.site_is_palm)[idx])
    assert res.ok and res.Q > 0, (res.Q, res.alphas)
    assert res.residual < 1e-6


def test_exact_normals_match_surface_query(bottle):
    from grasplib.proximity import SurfaceQuery

    d = CompoundDistance(bottle)
    x = np.array([[0.05, 0, 0], [0, 0.02, 0.0], [0, 0, 0.1]])
    sd, n = d.exact_normals(x)
    sq = SurfaceQuery(bottle)
    assert np.allclose(sd, sq.signed_distance(x))
    assert np.allclose(n, sq.closest(x)[3])
    assert sd[1] < 0 < sd[0]
