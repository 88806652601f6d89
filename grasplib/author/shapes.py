"""Mesh builders for generated objects: lathe profiles, lofts, tubes, slabs (metres, +z up).

Every builder returns a closed, consistently outward-oriented :class:`trimesh.Trimesh`. Compound objects (a
mug with a handle) are several closed parts concatenated (:func:`combine`): they overlap where they join,
each part watertight. The one primitive is :func:`ring_mesh`: a stack of closed rings (one ring a
cross-section) capped at both ends by a centre point; lathe profiles, lofts and swept tubes are all rings.

Used by :mod:`grasplib.author.families` and by ``datasets/paper17/shapes.py``.
"""
from __future__ import annotations

import numpy as np
import trimesh

from ..units import CM

__all__ = ["ring_mesh", "superellipse", "loft", "lathe", "rounded_profile", "slab", "tube", "arc", "sphere",
           "transform", "combine", "centred", "bottle_profile", "cup_profile", "cup_handle", "write_obj"]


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


def cup_profile(r_out: float, h: float, wall: float, fillet: float) -> np.ndarray:
    """Lathe profile of an open cup: outer wall up, over the rim, inner wall down to the inner floor."""
    outer = rounded_profile(0.0, h, r_out, fillet)
    outer = outer[outer[:, 1] < h - fillet * 0.99]
    r_in = r_out - wall
    t = np.linspace(0, np.pi, 7)
    rim = np.stack([r_in + wall / 2 + wall / 2 * np.cos(t), h + wall / 2 * np.sin(t) - wall / 2], 1)
    inner = np.array([[r_in, 1.2 * CM + fillet], [r_in - fillet, 1.2 * CM], [0.0, 1.2 * CM]])
    return np.vstack([[[0.0, 0.0]], outer, rim, inner])


def cup_handle(x_attach: float, z_mid: float, span: float, reach: float, a: float, b: float,
            n_path: int = 24) -> trimesh.Trimesh:
    """A C-shaped handle in the xz plane on the +x side: an elliptic arc whose ends sink into the body."""
    t = np.linspace(-np.pi / 2 - 0.25, np.pi / 2 + 0.25, n_path)
    path = np.stack([x_attach - 0.4 * CM + reach * np.cos(t), np.zeros_like(t), z_mid + span / 2 * np.sin(t)], 1)
    return tube(path, a, b, up=(0.0, 1.0, 0.0))


def write_obj(mesh, path, comment: str = "") -> None:
    """Write a mesh as OBJ text with fixed formatting (micrometre precision) so reruns are byte-identical."""
    from pathlib import Path

    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64) + 1
    lines = [f"# {comment}", "# units: m, +z up"] if comment else ["# units: m, +z up"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.round(v, 6) + 0.0]
    lines += [f"f {a} {b} {c}" for a, b, c in f]
    Path(path).write_text("\n".join(lines) + "\n")
