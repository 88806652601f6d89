"""Mesh builders for the paper17 stand-in objects: lathe profiles, lofts, tubes, superellipsoids.

Every builder returns a closed, consistently outward-oriented :class:`trimesh.Trimesh` in metres with +z up.
Compound objects (a mug with a handle, a pistol-shaped drill) are several closed parts concatenated: they
overlap where they join and are not watertight as one mesh, which the library accepts (with a warning).

The one primitive is :func:`ring_mesh`: a stack of closed rings (one ring a cross-section) capped at both
ends by a centre point. Lathe profiles, lofts and swept tubes are all rings.
"""
from __future__ import annotations

import numpy as np
import trimesh

CM = 0.01


def ring_mesh(rings: np.ndarray, start_cap: np.ndarray | None = None,
              end_cap: np.ndarray | None = None) -> trimesh.Trimesh:
    """Close a stack of rings into a mesh.

    Parameters
    ----------
    rings : (k, n, 3) float
        ``k`` cross-sections of ``n`` points each, in order along the stack.
    start_cap, end_cap : (3,) float or None
        Centre points fanned to the first and last ring; ``None`` uses the ring's centroid.

    Returns
    -------
    trimesh.Trimesh, outward-oriented (positive volume).
    """
    rings = np.asarray(rings, np.float64)
    k, n, _ = rings.shape
    start = rings[0].mean(axis=0) if start_cap is None else np.asarray(start_cap, np.float64)
    end = rings[-1].mean(axis=0) if end_cap is None else np.asarray(end_cap, np.float64)
    verts = np.vstack([rings.reshape(-1, 3), start, end])
    i_start, i_end = k * n, k * n + 1
    r = np.arange(k - 1)[:, None] * n
    j = np.arange(n)[None, :]
    a = (r + j).ravel()
    b = (r + (j + 1) % n).ravel()
    c = a + n
    d = b + n
    quads = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    jj = np.arange(n)
    fan0 = np.stack([np.full(n, i_start), (jj + 1) % n, jj], 1)
    last = (k - 1) * n
    fan1 = np.stack([np.full(n, i_end), last + jj, last + (jj + 1) % n], 1)
    mesh = trimesh.Trimesh(verts, np.concatenate([quads, fan0, fan1]), process=True)
    # rings may collapse to a point (a sphere's pole): drop the zero-area faces that leaves
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-12))
    mesh.remove_unreferenced_vertices()
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def superellipse(a: np.ndarray, b: np.ndarray, p: float, n: int) -> np.ndarray:
    """(k, n, 2) points of the curves ``|x/a|^p + |y/b|^p = 1`` for half-widths ``a``, ``b`` of shape (k,)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    e = 2.0 / p
    x = np.sign(c) * np.abs(c) ** e
    y = np.sign(s) * np.abs(s) ** e
    a = np.atleast_1d(np.asarray(a, np.float64))[:, None]
    b = np.atleast_1d(np.asarray(b, np.float64))[:, None]
    return np.stack([a * x, b * y], axis=-1)


def loft(z, a, b=None, p: float = 2.0, n: int = 48) -> trimesh.Trimesh:
    """A solid lofted along +z through superelliptic sections.

    Parameters
    ----------
    z : (k,) float, heights (m), increasing
    a, b : (k,) float, half-widths along x and y (m); ``b=None`` means circular (``b = a``)
    p : superellipse exponent (2 = ellipse, larger = squarer)
    n : points per section
    """
    z = np.asarray(z, np.float64)
    a = np.asarray(a, np.float64)
    b = a if b is None else np.asarray(b, np.float64)
    xy = superellipse(np.maximum(a, 1e-5), np.maximum(b, 1e-5), p, n)
    rings = np.concatenate([xy, np.broadcast_to(z[:, None, None], (len(z), n, 1))], axis=-1)
    return ring_mesh(rings, start_cap=[0, 0, z[0]], end_cap=[0, 0, z[-1]])


def lathe(profile_rz, n: int = 48) -> trimesh.Trimesh:
    """A solid of revolution about +z from a profile of (radius, height) rows (m), bottom to top."""
    pr = np.asarray(profile_rz, np.float64)
    return loft(pr[:, 1], pr[:, 0], p=2.0, n=n)


def rounded_profile(z0: float, z1: float, radius: float, fillet: float, k: int = 6) -> np.ndarray:
    """(m, 2) lathe profile of a cylinder of ``radius`` from ``z0`` to ``z1`` with filleted edges."""
    t = np.linspace(0, np.pi / 2, k)
    bottom = np.stack([radius - fillet + fillet * np.sin(t), z0 + fillet - fillet * np.cos(t)], 1)
    top = np.stack([radius - fillet + fillet * np.cos(t), z1 - fillet + fillet * np.sin(t)], 1)
    return np.vstack([[[radius - fillet, z0]], bottom[1:], top[:-1], [[radius - fillet, z1]]])


def slab(lx: float, ly: float, lz: float, corner: float = 0.25, edge: float = 0.3,
         p: float = 6.0, k: int = 8, n: int = 64) -> trimesh.Trimesh:
    """A rounded slab (phone, remote, book), centred at the origin.

    ``corner`` sets the plan-view squareness through the superellipse exponent ``p``; ``edge`` is the
    fraction of the half-thickness over which the top and bottom edges round off.
    """
    hz = lz / 2
    r = edge * hz
    t = np.linspace(0, np.pi / 2, k)
    # inset of the section near the faces: a quarter circle of radius r
    zs = np.concatenate([-hz + r - r * np.cos(t), hz - r + r * np.sin(t)])
    inset = np.concatenate([r - r * np.sin(t), r - r * np.cos(t)])
    return loft(zs, lx / 2 - inset, ly / 2 - inset, p=p, n=n)


def tube(path, a, b=None, n: int = 16, up=(0.0, 0.0, 1.0)) -> trimesh.Trimesh:
    """A solid swept along a polyline with elliptical sections.

    Parameters
    ----------
    path : (k, 3) float, the centre line (m)
    a, b : float or (k,), section half-widths (m) along the path's normal (in the plane of ``up``) and binormal
    up : a direction not parallel to the path, fixing the section's orientation
    """
    path = np.asarray(path, np.float64)
    k = len(path)
    a = np.broadcast_to(np.asarray(a, np.float64), (k,))
    b = a if b is None else np.broadcast_to(np.asarray(b, np.float64), (k,))
    tang = np.gradient(path, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    binorm = np.cross(tang, np.asarray(up, np.float64))
    binorm /= np.linalg.norm(binorm, axis=1, keepdims=True)
    norm = np.cross(binorm, tang)
    xy = superellipse(a, b, 2.0, n)  # (k, n, 2)
    rings = path[:, None, :] + xy[..., :1] * norm[:, None, :] + xy[..., 1:] * binorm[:, None, :]
    return ring_mesh(rings)


def arc(center, radius: float, angles, plane=((1, 0, 0), (0, 0, 1))) -> np.ndarray:
    """(k, 3) points of a circular arc ``center + r (cos t u + sin t v)`` in the plane spanned by (u, v)."""
    u, v = (np.asarray(w, np.float64) for w in plane)
    t = np.asarray(angles, np.float64)[:, None]
    return np.asarray(center, np.float64) + radius * (np.cos(t) * u + np.sin(t) * v)


def sphere(diameter: float, subdivisions: int = 3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=diameter / 2)


def transform(mesh: trimesh.Trimesh, rotation_axis=None, angle: float = 0.0, translate=(0, 0, 0)):
    """A copy rotated about an axis through the origin, then translated (m)."""
    m = mesh.copy()
    if rotation_axis is not None and angle:
        m.apply_transform(trimesh.transformations.rotation_matrix(angle, rotation_axis))
    m.apply_translation(translate)
    return m


def combine(*parts: trimesh.Trimesh) -> trimesh.Trimesh:
    """Concatenate closed parts into one mesh (overlapping where they join; not a boolean union)."""
    return trimesh.util.concatenate(list(parts))


def centred(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh translated so its bounding-box centre is the origin."""
    m = mesh.copy()
    m.apply_translation(-m.bounds.mean(axis=0))
    return m


# ---------------------------------------------------------------------------------------------------------
# the 17 database objects and 3 query objects, from real-world dimensions
# ---------------------------------------------------------------------------------------------------------

def bottle_profile(r_body: float, h_body: float, r_neck: float, h_shoulder: float, h_neck: float,
                   r_cap: float, h_cap: float, fillet: float = 0.6 * CM, waist: float = 0.0,
                   k: int = 10) -> np.ndarray:
    """Lathe profile (radius, z) of a bottle: filleted base, body (optional waist), shoulder, neck, cap."""
    base = rounded_profile(0.0, h_body, r_body, fillet)[:-1]  # up to the top of the body wall
    base = base[base[:, 1] < h_body - 1e-9]
    if waist:
        # a gentle hourglass: narrows the middle of the body wall (coke bottle)
        zz = np.linspace(fillet, h_body - 1e-3, 9)[1:-1]
        rr = r_body - waist * np.sin(np.pi * (zz - fillet) / (h_body - fillet)) ** 2
        base = np.vstack([base[base[:, 1] <= fillet + 1e-9], np.stack([rr, zz], 1)])
    t = np.linspace(0, 1, k)
    shoulder = np.stack([r_neck + (r_body - r_neck) * (1 + np.cos(np.pi * t)) / 2,
                         h_body + h_shoulder * t], 1)
    z_neck = h_body + h_shoulder
    top = np.array([[r_neck, z_neck + h_neck],
                    [r_cap, z_neck + h_neck], [r_cap, z_neck + h_neck + h_cap],
                    [0.0, z_neck + h_neck + h_cap]])
    return np.vstack([[[0.0, 0.0]], base, shoulder, top])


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


def _cup_profile(r_out: float, h: float, wall: float, fillet: float) -> np.ndarray:
    """Lathe profile of an open cup: outer wall up, over the rim, inner wall down to the inner floor."""
    outer = rounded_profile(0.0, h, r_out, fillet)
    outer = outer[outer[:, 1] < h - fillet * 0.99]
    r_in = r_out - wall
    t = np.linspace(0, np.pi, 7)
    rim = np.stack([r_in + wall / 2 + wall / 2 * np.cos(t), h + wall / 2 * np.sin(t) - wall / 2], 1)
    inner = np.array([[r_in, 1.2 * CM + fillet], [r_in - fillet, 1.2 * CM], [0.0, 1.2 * CM]])
    return np.vstack([[[0.0, 0.0]], outer, rim, inner])


def _handle(x_attach: float, z_mid: float, span: float, reach: float, a: float, b: float,
            n_path: int = 24) -> trimesh.Trimesh:
    """A C-shaped handle in the xz plane on the +x side: an elliptic arc whose ends sink into the body."""
    t = np.linspace(-np.pi / 2 - 0.25, np.pi / 2 + 0.25, n_path)
    path = np.stack([x_attach - 0.4 * CM + reach * np.cos(t), np.zeros_like(t), z_mid + span / 2 * np.sin(t)], 1)
    return tube(path, a, b, up=(0.0, 1.0, 0.0))


def mug():
    # coffee mug: 8.2 cm diameter, 9.5 cm tall, handle 8 cm tall reaching 3 cm out
    body = lathe(_cup_profile(4.1 * CM, 9.5 * CM, 0.6 * CM, 0.8 * CM))
    handle = _handle(4.1 * CM, 4.9 * CM, 6.4 * CM, 3.0 * CM, 0.55 * CM, 0.9 * CM)
    return centred(combine(body, handle))


def milk_jar():
    # 2 L milk jug: 11 cm diameter, 22 cm tall, handle on the shoulder
    prof = bottle_profile(5.5 * CM, 15.0 * CM, 2.0 * CM, 4.5 * CM, 1.5 * CM, 2.2 * CM, 1.2 * CM, fillet=1.2 * CM)
    body = lathe(prof)
    handle = _handle(5.0 * CM, 13.0 * CM, 9.0 * CM, 3.5 * CM, 0.7 * CM, 1.1 * CM)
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
