"""Mesh builders for the paper17 stand-in objects: lathe profiles, lofts, tubes, superellipsoids.

Every builder returns a closed, consistently outward-oriented :class:`trimesh.Trimesh` in metres with +z up.
Compound objects (a mug with a handle, a pistol-shaped drill) are several closed parts concatenated: they
overlap where they join and are not watertight as one mesh, which the library accepts (with a warning).

The one primitive is :func:`ring_mesh`: a stack of closed rings (one ring a cross-section) capped at both
ends by a centre point. Lathe profiles, lofts and swept tubes are all rings.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from grasplib.author.shapes import (  # noqa: F401
    CM,
    arc,
    bottle_profile,
    centred,
    combine,
    cup_handle,
    cup_profile,
    lathe,
    loft,
    ring_mesh,
    rounded_profile,
    slab,
    sphere,
    superellipse,
    transform,
    tube,
)

# ---------------------------------------------------------------------------------------------------------
# the 17 database objects and 3 query objects, from real-world dimensions
# ---------------------------------------------------------------------------------------------------------

def softball():
    return sphere(9.7 * CM)


def baseball():
    return sphere(7.4 * CM)


def small_ball():
    return sphere(5.0 * CM)


def sauce_jar():
    # pasta-sauce jar: 8 cm diameter, 13 cm body, wide lid
    prof = bottle_profile(4.0 * CM, 10.5 * CM, 3.4 * CM, 1.2 * CM, 0.4 * CM, 3.6 * CM, 1.4 * CM, fillet=1.0 * CM)
    return centred(lathe(prof))


def jelly_jar():
    # jam jar: 6.6 cm diameter, 10 cm tall
    prof = bottle_profile(3.3 * CM, 7.5 * CM, 2.9 * CM, 0.8 * CM, 0.3 * CM, 3.1 * CM, 1.3 * CM, fillet=0.8 * CM)
    return centred(lathe(prof))


def mug():
    # coffee mug: 8.2 cm diameter, 9.5 cm tall, handle 8 cm tall reaching 3 cm out
    body = lathe(cup_profile(4.1 * CM, 9.5 * CM, 0.6 * CM, 0.8 * CM))
    handle = cup_handle(4.1 * CM, 4.9 * CM, 6.4 * CM, 3.0 * CM, 0.55 * CM, 0.9 * CM)
    return centred(combine(body, handle))


def milk_jar():
    # 2 L milk jug: 11 cm diameter, 22 cm tall, handle on the shoulder
    prof = bottle_profile(5.5 * CM, 15.0 * CM, 2.0 * CM, 4.5 * CM, 1.5 * CM, 2.2 * CM, 1.2 * CM, fillet=1.2 * CM)
    body = lathe(prof)
    handle = cup_handle(5.0 * CM, 13.0 * CM, 9.0 * CM, 3.5 * CM, 0.7 * CM, 1.1 * CM)
    return centred(combine(body, handle))


def large_book():
    # hardback: 28 x 21.5 x 3 cm
    return slab(21.5 * CM, 28.0 * CM, 3.0 * CM, edge=0.15, p=14.0, k=4)


def cd_case():
    # jewel case: 14.2 x 12.5 x 1.0 cm
    return slab(14.2 * CM, 12.5 * CM, 1.0 * CM, edge=0.3, p=14.0, k=4)


def coke_bottle():
    # 500 ml PET bottle: 6.6 cm diameter, 20.5 cm tall, waisted body
    prof = bottle_profile(3.3 * CM, 13.0 * CM, 1.25 * CM, 4.5 * CM, 1.5 * CM, 1.5 * CM, 1.5 * CM,
                          fillet=1.0 * CM, waist=0.35 * CM)
    return centred(lathe(prof))


def light_bulb():
    # A19 bulb: 6 cm globe, 10.7 cm tall, E26 screw base 2.6 cm diameter
    t = np.radians(np.linspace(-50.0, 90.0, 16))
    globe = np.stack([3.0 * CM * np.cos(t), 7.7 * CM + 3.0 * CM * np.sin(t)], 1)
    screw_z = np.linspace(0.4 * CM, 2.6 * CM, 9)
    screw_r = 1.3 * CM + 0.08 * CM * np.cos(np.linspace(0, 8 * np.pi, 9))
    neck = np.stack([np.linspace(1.35 * CM, globe[0, 0], 6), np.linspace(2.6 * CM, globe[0, 1], 6)], 1)[1:-1]
    prof = np.vstack([[[0.0, 0.0], [0.5 * CM, 0.0], [1.0 * CM, 0.2 * CM]],
                      np.stack([screw_r, screw_z], 1), neck, globe])
    prof[-1, 0] = 0.0
    return centred(lathe(prof))


def water_bottle():
    # 600 ml water bottle: 7 cm diameter, 21 cm tall
    prof = bottle_profile(3.5 * CM, 15.5 * CM, 1.3 * CM, 3.5 * CM, 0.8 * CM, 1.6 * CM, 1.4 * CM, fillet=0.8 * CM)
    return centred(lathe(prof))


def _pistol(body_len: float, body_r: float, nose_len: float, nose_r: float, handle_len: float,
            handle_a: float, handle_b: float, tilt: float, base: tuple | None, extra=()) -> trimesh.Trimesh:
    """A pistol shape: a barrel along +x, a handle hanging below it raked back by ``tilt``, an optional base."""
    barrel = transform(lathe(rounded_profile(0.0, body_len, body_r, 0.8 * body_r)), (0, 1, 0), np.pi / 2)
    nose = transform(lathe(rounded_profile(0.0, nose_len + 0.5 * CM, nose_r, 0.3 * nose_r)), (0, 1, 0), np.pi / 2,
                     translate=(body_len - 0.5 * CM, 0, 0))
    # handle: elliptic section (a front-back, b side-side), from inside the barrel downward, raked back
    z = np.linspace(0.0, handle_len + body_r, 12)
    handle = loft(z, np.full_like(z, handle_a), np.full_like(z, handle_b), p=2.2, n=32)
    handle = transform(handle, (0, 1, 0), np.pi - tilt, translate=(0.35 * body_len, 0, 0.3 * body_r))
    rot = trimesh.transformations.rotation_matrix(np.pi - tilt, (0, 1, 0))[:3, :3]
    axis = -rot @ np.array([0.0, 0.0, 1.0])  # from the grip's foot up toward the barrel
    grip_centre = np.array([0.35 * body_len, 0, 0.3 * body_r]) - (0.5 * handle_len + body_r) * axis
    parts = [barrel, nose, handle, *extra]
    if base is not None:
        bx, by, bz = base
        foot = handle.bounds[0]
        box = slab(bx, by, bz, edge=0.4, p=6.0, k=5)
        box.apply_translation([foot[0] + bx / 2 - 1.0 * CM, 0, foot[2] + bz / 2 + 0.5 * CM])
        parts.append(box)
    return combine(*parts), grip_centre, axis


def grip_axis(builder) -> tuple[np.ndarray, np.ndarray]:
    """The handle of a pistol-shaped object in its final (centred) frame: (centre (3,), unit axis (3,) up)."""
    m, centre, axis = builder(with_grip=True)
    return centre - m.bounds.mean(axis=0), axis


def drill(with_grip: bool = False):
    # cordless drill: barrel 19 x 6.4 cm, chuck 4.5 x 4 cm, handle 12 cm (4.6 x 3.4 cm elliptic), battery 11x8x6 cm
    m, c, a = _pistol(19.0 * CM, 3.2 * CM, 4.5 * CM, 2.0 * CM, 12.0 * CM, 2.3 * CM, 1.7 * CM, np.radians(14),
                      (11.0 * CM, 8.0 * CM, 6.0 * CM))
    return (m, c, a) if with_grip else centred(m)


def bubble_gun(with_grip: bool = False):
    # toy bubble gun: barrel 14 x 5 cm, bubble ring 8 cm, handle 9 cm (3.6 x 2.6 cm)
    ring = trimesh.creation.torus(3.6 * CM, 0.6 * CM, major_sections=40, minor_sections=12)
    ring = transform(ring, (0, 1, 0), np.pi / 2, translate=(16.5 * CM, 0, 0))
    m, c, a = _pistol(14.0 * CM, 2.5 * CM, 3.0 * CM, 1.6 * CM, 9.0 * CM, 1.8 * CM, 1.3 * CM, np.radians(18),
                      None, extra=(ring,))
    return (m, c, a) if with_grip else centred(m)


def phone():
    # cordless phone handset: 15 x 5 x 2.6 cm
    return slab(5.0 * CM, 15.0 * CM, 2.6 * CM, edge=0.55, p=5.0, k=7)


def remote_control():
    # TV remote: 20 x 5 x 2.4 cm
    return slab(5.0 * CM, 20.0 * CM, 2.4 * CM, edge=0.5, p=5.0, k=7)


def mouse():
    # computer mouse: 11.5 x 6.2 x 3.8 cm, a dome higher toward the back
    k = 14
    t = np.linspace(0, np.pi / 2, k)
    z = 3.8 * CM * np.sin(t)
    z = np.concatenate([[0.0], z[1:]])
    a = 3.1 * CM * np.cos(t) ** 0.6 + 1e-4
    b = 5.75 * CM * np.cos(t) ** 0.45 + 1e-4
    m = loft(z, a, b, p=2.6, n=48)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 0, 1)))  # long axis along x
    return centred(m)


def mouthwash():
    # 1 L mouthwash bottle: 9 x 6 cm rounded-rectangular body, 24 cm tall, narrow neck and cap
    z = np.array([0.0, 0.3, 0.8, 4.0, 8.0, 12.0, 15.0, 17.0, 18.5, 19.5, 20.2, 20.2, 23.8]) * CM
    a = np.array([4.0, 4.4, 4.5, 4.4, 4.1, 4.3, 4.5, 4.2, 3.0, 1.6, 1.5, 1.8, 1.8]) * CM
    b = np.array([2.6, 2.9, 3.0, 3.0, 2.9, 2.9, 3.0, 2.8, 2.2, 1.5, 1.5, 1.8, 1.8]) * CM
    return centred(loft(z, a, b, p=3.0, n=56))


def spray_bottle():
    # trigger spray bottle: 9 cm diameter body 17 cm tall, trigger head 10 x 4 cm on top
    prof = bottle_profile(4.5 * CM, 14.0 * CM, 1.6 * CM, 3.0 * CM, 1.0 * CM, 2.0 * CM, 1.5 * CM, fillet=1.0 * CM)
    body = lathe(prof)
    top = float(prof[:, 1].max())
    head = transform(slab(3.0 * CM, 10.0 * CM, 4.2 * CM, edge=0.5, p=4.0, k=5, n=40), (0, 0, 1), np.pi / 2,
                     translate=(1.5 * CM, 0, top + 2.0 * CM))
    nozzle = transform(lathe(rounded_profile(0, 2.0 * CM, 0.8 * CM, 0.2 * CM), n=20), (0, 1, 0), np.pi / 2,
                       translate=(6.0 * CM, 0, top + 2.6 * CM))
    trigger = transform(slab(1.2 * CM, 1.8 * CM, 4.5 * CM, edge=0.5, p=4.0, k=4, n=24), (0, 1, 0), np.radians(-20),
                        translate=(5.0 * CM, 0, top - 1.0 * CM))
    return centred(combine(body, head, nozzle, trigger))


def sander():
    # random-orbit sander: 12.5 cm pad, body tapering to a 6 cm palm grip dome, 15 cm tall
    prof = np.array([[0.0, 0.0], [6.0, 0.0], [6.25, 0.5], [6.25, 2.0], [5.2, 2.6], [4.6, 3.5], [4.0, 6.0],
                     [3.6, 8.5], [3.9, 10.0], [4.3, 11.5], [4.1, 13.0], [3.2, 14.2], [1.8, 14.9],
                     [0.0, 15.1]]) * CM
    body = lathe(prof, n=56)
    # dust port sticking out the back
    port = transform(lathe(rounded_profile(0, 6.0 * CM, 1.6 * CM, 0.3 * CM), n=24), (0, 1, 0), -np.pi / 2,
                     translate=(-2.5 * CM, 0, 4.5 * CM))
    return centred(combine(body, port))


#: name -> (builder, mass kg, role). Masses: typical filled / retail weights.
OBJECTS = {
    "softball": (softball, 0.19, "database"),
    "baseball": (baseball, 0.145, "database"),
    "small_ball": (small_ball, 0.06, "database"),
    "sauce_jar": (sauce_jar, 0.68, "database"),
    "mug": (mug, 0.35, "database"),
    "jelly_jar": (jelly_jar, 0.45, "database"),
    "milk_jar": (milk_jar, 2.1, "database"),
    "large_book": (large_book, 1.3, "database"),
    "cd_case": (cd_case, 0.1, "database"),
    "coke_bottle": (coke_bottle, 0.54, "database"),
    "light_bulb": (light_bulb, 0.03, "database"),
    "water_bottle": (water_bottle, 0.62, "database"),
    "drill": (drill, 1.4, "database"),
    "bubble_gun": (bubble_gun, 0.3, "database"),
    "phone": (phone, 0.14, "database"),
    "remote_control": (remote_control, 0.12, "database"),
    "mouse": (mouse, 0.1, "database"),
    "mouthwash": (mouthwash, 1.1, "query"),
    "spray_bottle": (spray_bottle, 0.75, "query"),
    "sander": (sander, 1.5, "query"),
}
