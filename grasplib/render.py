"""Pictures of grasps: PNG (a numpy z-buffer, :mod:`grasplib.raster`, written by Pillow) and GLB scenes (trimesh).

The posed hand is drawn from its collision capsules (shaded tubes), its 38 sites as dots (contacts
highlighted) and the object mesh, all in the frame the wrist pose maps into (the object frame). Very large
meshes are simplified by vertex clustering first. Pillow and trimesh are imported inside the functions:
importing this module is cheap.
"""
from __future__ import annotations

import functools
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["render_grasp_png", "export_glb", "export_grasp_glb", "hand_mesh", "capsule_polygons",
           "simplify_mesh", "VIEWS"]

#: name -> (elevation, azimuth) in degrees, matplotlib's convention (object frame, +z up)
VIEWS = {"front": (12.0, -90.0), "side": (12.0, 0.0), "top": (89.0, -90.0), "iso": (25.0, -55.0),
         "back": (12.0, 90.0)}

HAND_RGBA = (0.93, 0.75, 0.62, 1.0)
OBJECT_RGBA = (0.55, 0.65, 0.80, 1.0)
SITE_RGB = (0.25, 0.25, 0.25)
CONTACT_RGB = (0.85, 0.1, 0.1)


def _mesh_arrays(mesh):
    """(vertices (n, 3), faces (f, 3)) of a trimesh, an ObjectRecord, or a (vertices, faces) pair."""
    if mesh is None:
        return None
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        v, f = mesh
    else:
        v, f = mesh.vertices, mesh.faces
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def simplify_mesh(vertices, faces, max_faces: int = 4000):
    """Vertex-clustering simplification: snap vertices to a grid, merge, drop collapsed faces.

    Parameters
    ----------
    vertices : (n, 3) ; faces : (f, 3)
    max_faces : target upper bound; the grid is refined until the face count is just under it

    Returns
    -------
    (vertices (n', 3), faces (f', 3)), unchanged if already small enough.
    """
    if len(faces) <= max_faces:
        return vertices, faces
    lo = vertices.min(0)
    extent = float(np.max(vertices.max(0) - lo)) or 1.0
    best = None
    for cells in (64, 48, 36, 28, 22, 16, 12):  # fewer cells, fewer faces
        q = np.floor((vertices - lo) / extent * cells).astype(np.int64)
        _, cluster, counts = np.unique(q, axis=0, return_inverse=True, return_counts=True)
        cluster = cluster.ravel()
        nv = len(counts)
        centre = np.zeros((nv, 3))
        np.add.at(centre, cluster, vertices)
        centre /= counts[:, None]
        f = cluster[faces]
        ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        f = f[ok]
        best = (centre, f)
        if len(f) <= max_faces:
            break
    return best


def capsule_polygons(a, b, r, n_around: int = 12, n_cap: int = 3, n_len: int = 4):
    """Quads approximating capsules, vectorised over capsules.

    Parameters
    ----------
    a, b : (C, 3) axis ends ; r : (C,) radii

    Returns
    -------
    quads : (C * Q, 4, 3) polygon corners ; normals : (C * Q, 3) outward normals at the quad centres
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    r = np.asarray(r, np.float64)
    u = b - a
    L = np.linalg.norm(u, axis=1, keepdims=True)
    u = np.where(L > 1e-12, u / np.maximum(L, 1e-12), [0.0, 1.0, 0.0])
    ref = np.where(np.abs(u[:, 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    e1 = np.cross(ref, u)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    phi = np.linspace(0, 2 * np.pi, n_around + 1)
    # latitude from -pi/2 (pole at a) to +pi/2 (pole at b); the cylinder is rings at latitude 0 between the
    # caps, cut into n_len pieces so that matplotlib's per-polygon depth sort works on long phalanges
    lat = np.concatenate([np.linspace(-np.pi / 2, 0, n_cap + 1), np.zeros(n_len - 1),
                          np.linspace(0, np.pi / 2, n_cap + 1)])
    end = np.concatenate([np.zeros(n_cap + 1), np.arange(1, n_len) / n_len, np.ones(n_cap + 1)])
    cl, sl = np.cos(lat), np.sin(lat)
    # directions (C, n_lat, n_phi, 3)
    ring = (np.cos(phi)[None, None, :, None] * e1[:, None, None, :]
            + np.sin(phi)[None, None, :, None] * e2[:, None, None, :])
    dirs = cl[None, :, None, None] * ring + sl[None, :, None, None] * u[:, None, None, :]
    centres = a[:, None, None, :] + end[None, :, None, None] * (b - a)[:, None, None, :]
    pts = centres + r[:, None, None, None] * dirs
    quads = np.stack([pts[:, :-1, :-1], pts[:, :-1, 1:], pts[:, 1:, 1:], pts[:, 1:, :-1]], axis=3)
    nrm = dirs[:, :-1, :-1] + dirs[:, :-1, 1:] + dirs[:, 1:, 1:] + dirs[:, 1:, :-1]
    quads = quads.reshape(-1, 4, 3)
    nrm = nrm.reshape(-1, 3)
    n = np.linalg.norm(nrm, axis=1, keepdims=True)
    keep = n[:, 0] > 1e-9  # the duplicated equator row gives zero-height quads with valid normals; poles are fine
    return quads[keep], nrm[keep] / n[keep]


def _view_vector(elev, azim):
    e, a = np.deg2rad(elev), np.deg2rad(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _shade(rgba, normals, eye):
    """Lambert shading lit from the camera (plus a little from above) so tubes read as round.

    rgba : (4,) or (n, 4) base colours ; normals : (n, 3) ; eye : (3,) unit vector toward the camera
    """
    light = eye + np.array([0.0, 0.0, 0.6])
    light /= np.linalg.norm(light)
    k = 0.35 + 0.65 * np.abs(normals @ light)
    out = np.array(np.broadcast_to(np.asarray(rgba, np.float64), (len(normals), 4)))
    out[:, :3] = np.clip(out[:, :3] * k[:, None], 0, 1)
    return out


def _contact_indices(hand, contacts):
    if contacts is None:
        return np.zeros(0, np.int64)
    return np.array([hand.site_index(c) if isinstance(c, str) else int(c) for c in contacts], np.int64)


def render_grasp_png(path, hand, q, wrist=None, mesh=None, contacts=None, views=("front", "side"), title=None,
                     extra_hands=(), max_faces: int = 20000, dpi: int = 110, show_sites: bool = True):
    """Draw a posed hand (and optionally an object) in several views side by side, equal scale.

    Every pixel shows its nearest surface (a z-buffer, :mod:`grasplib.raster`), so a finger inside the
    object is hidden where it is inside; the object is drawn semi-transparent over the hand behind it, and
    outlines mark both silhouettes. A scale bar gives the size.

    Parameters
    ----------
    path : str or Path
        Output PNG file (folders are created).
    hand : HandModel
    q : (n_dof,) joint angles, rad
    wrist : (4, 4) hand frame in the object frame, or None (hand frame)
    mesh : trimesh / ObjectRecord / (vertices, faces), in the object frame, or None
    contacts : site names or indices to highlight (red)
    views : names from :data:`VIEWS` or (elev, azim) pairs in degrees
    title : figure title
    extra_hands : more hands to draw, a sequence of (q, wrist, rgba)
    max_faces : the mesh is simplified to at most this many faces
    dpi : pixels per inch of a 4.6-inch view (110: 506 pixels a view)
    show_sites : draw the contact sites (visible ones dark, hidden ones faint)

    Returns
    -------
    Path of the written file.
    """
    from PIL import Image, ImageDraw

    from .raster import orthographic

    for v in views:
        if isinstance(v, str) and v not in VIEWS:
            raise ValueError(f"unknown view {v!r}; views: {', '.join(VIEWS)} or (elev, azim)")
    views = [VIEWS[v] if isinstance(v, str) else tuple(v) for v in views]

    q = np.asarray(q, np.float64)
    hands = [(q, wrist, HAND_RGBA)] + [(np.asarray(h[0], np.float64), h[1], h[2]) for h in extra_hands]
    hand_tris, hand_nrm, hand_rgb = [], [], []
    for hq, hw, rgba in hands:
        a, b, r = hand.capsules(hq, hw)
        qd, nm = capsule_polygons(a, b, r)
        hand_tris.append(np.concatenate([qd[:, [0, 1, 2]], qd[:, [0, 2, 3]]]))
        hand_nrm.append(np.concatenate([nm, nm]))
        hand_rgb.append(np.broadcast_to(np.asarray(rgba[:3], np.float64), (2 * len(qd), 3)))
    hand_tris = np.concatenate(hand_tris)
    hand_nrm = np.concatenate(hand_nrm)
    hand_rgb = np.concatenate(hand_rgb)
    pos, nrm = hand.sites(q, wrist)
    contact_idx = _contact_indices(hand, contacts)

    tri = tri_nrm = f = None
    arrays = _mesh_arrays(mesh)
    if arrays is not None:
        v, f = simplify_mesh(*arrays, max_faces=max_faces)
        tri = v[f]
        tri_nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        tri_nrm /= np.maximum(np.linalg.norm(tri_nrm, axis=1, keepdims=True), 1e-300)
    # a closed, consistently outward-wound mesh (trimesh's is_volume), drawn as given: its faces turned away
    # from the camera are behind its front everywhere and can be skipped
    closed = (arrays is not None and len(f) == len(arrays[1]) and getattr(mesh, "is_volume", False) is True)

    allp = np.concatenate([hand_tris.reshape(-1, 3)] + ([tri.reshape(-1, 3)] if tri is not None else []))
    # bound the view by the finite points only, and say which input was not finite
    finite = np.all(np.isfinite(allp), axis=1)
    if not finite.all():
        bad = [name for name, arr in (("hand (q, wrist)", hand_tris.reshape(-1, 3)),
                                      ("mesh", tri.reshape(-1, 3) if tri is not None else np.zeros((0, 3))))
               if not np.all(np.isfinite(arr))]
        log.warning("render %s: non-finite coordinates in %s are not drawn", path, " and ".join(bad))
        if not finite.any():
            raise ValueError(f"render {path}: no finite coordinates to draw ({' and '.join(bad)})")
        allp = allp[finite]
    lo, hi = allp.min(0), allp.max(0)
    centre = 0.5 * (lo + hi)
    # the bounding sphere fits every view direction; 4 % margin
    half = 1.04 * 0.5 * float(np.linalg.norm(hi - lo))
    if not half > 0:  # a single point: any small cube around it
        half = 0.05

    size = int(round(4.6 * dpi))
    ss = 1.5  # supersampling for smooth edges
    S = int(round(size * ss))
    band = int(round(0.22 * dpi)) if title else 0
    label_h = int(round(0.16 * dpi))
    canvas = Image.new("RGB", (size * len(views), size + band), "white")
    draw = ImageDraw.Draw(canvas)
    font = _font(int(round(0.1 * dpi)))
    for i, (elev, azim) in enumerate(views):
        eye = _view_vector(elev, azim)
        img = _render_view(hand_tris, hand_nrm, hand_rgb, tri, tri_nrm, eye, centre, half, S, cull_object=closed)
        view = Image.fromarray(img)
        if show_sites:
            _draw_sites(view, pos, nrm, contact_idx, eye, centre, half, S, ss,
                        orthographic, rasterize_depth=img.zbuf)
        view = view.resize((size, size), Image.LANCZOS)
        canvas.paste(view, (i * size, band))
        _scale_bar(draw, i * size, band + size, size, half, font)
        draw.text((i * size + 6, band + 4), f"elev {elev:.0f}, azim {azim:.0f}", fill=(90, 90, 90), font=font)
    if title:
        draw.text((8, max(2, (band - label_h) // 2)), str(title), fill=(20, 20, 20), font=_font(int(0.13 * dpi)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path, optimize=False, compress_level=1)  # zlib level 1: half the encoding time, +15 % bytes
    log.info("wrote %s", path)
    return path


class _ViewImage(np.ndarray):
    """An (S, S, 3) uint8 image that carries the nearest depth of what it shows (for site visibility)."""

    zbuf: "_NearestDepth"


class _NearestDepth:
    """The nearer of two depth images, taken only where indexed (the sites' pixels): ``d[rows, cols]``.

    The full ``np.minimum`` of two S×S images cost more than the 38 look-ups it serves."""

    def __init__(self, *images):
        self.images = images

    def __getitem__(self, key):
        out = self.images[0][key]
        for im in self.images[1:]:
            out = np.minimum(out, im[key])
        return out


def _render_view(hand_tris, hand_nrm, hand_rgb, tri, tri_nrm, eye, centre, half, S, cull_object=False):
    """One view: the hand and the object rasterised separately, then composited (object 40 % transparent).

    Colours are computed only at the pixels something covers (the rest stays white): full-image float
    temporaries cost more than the rasterising on this kind of machine (fresh memory is slow to fault in).
    """
    from .raster import orthographic, rasterize

    # the capsules are closed convex tubes: a face turned clearly away from the camera is always behind the
    # front of its own tube, so it can never be the nearest surface (half the hand's pixels to rasterise)
    front = np.flatnonzero(hand_nrm @ eye > -0.2)
    xy, z = orthographic(hand_tris[front], eye, centre, half, S)
    zh, th = rasterize(xy, z, S, S)
    th = np.where(th >= 0, front[th], -1)
    hand_col = _shade(np.concatenate([hand_rgb, np.ones((len(hand_rgb), 1))], axis=1), hand_nrm, eye)[:, :3]
    has_h = th >= 0
    depth = _NearestDepth(zh)
    if tri is not None:
        keep = np.flatnonzero(tri_nrm @ eye > -0.05) if cull_object else slice(None)
        xy, z = orthographic(tri[keep], eye, centre, half, S)
        zo, to = rasterize(xy, z, S, S)
        if cull_object:
            to = np.where(to >= 0, keep[to], -1)
        has_o = to >= 0
        covered = np.flatnonzero(has_h | has_o)
        depth = _NearestDepth(zh, zo)
    else:
        covered = np.flatnonzero(has_h)
    # the covered pixels' colours (float, background 1), composited as a full image would be
    col = np.ones((len(covered), 3))
    h = th.ravel()[covered]
    on_h = h >= 0
    col[on_h] = hand_col[h[on_h]]
    if tri is not None:
        obj_col = _shade((*OBJECT_RGBA[:3], 1.0), tri_nrm, eye)[:, :3]
        o = to.ravel()[covered]
        # the object is in front (or alone) at these pixels
        over = (o >= 0) & ~(on_h & (zh.ravel()[covered] <= zo.ravel()[covered]))
        alpha = 0.6
        col[over] = alpha * obj_col[o[over]] + (1 - alpha) * col[over]
        _outline(col, covered, has_o, (0.25, 0.3, 0.4))
    _outline(col, covered, has_h, (0.35, 0.22, 0.15))
    img = np.full((S, S, 3), 255, np.uint8)
    img.reshape(-1, 3)[covered] = (np.clip(col, 0, 1) * 255).astype(np.uint8)
    img = img.view(_ViewImage)
    img.zbuf = depth
    return img


def _outline(col, covered, mask, rgb):
    """Darken the pixels of ``mask`` that border pixels outside it (a silhouette line); ``col`` holds the
    colours of the pixels ``covered`` (sorted flat indices, a superset of ``mask``'s)."""
    edge = np.zeros_like(mask)
    edge[1:] |= mask[1:] != mask[:-1]
    edge[:, 1:] |= mask[:, 1:] != mask[:, :-1]
    edge &= mask
    col[np.searchsorted(covered, np.flatnonzero(edge))] = rgb


def _draw_sites(view, pos, nrm, contact_idx, eye, centre, half, S, ss, orthographic, rasterize_depth):
    """Sites as dots: dark where visible, faint where hidden; contacts larger and red."""
    from PIL import ImageDraw

    d = ImageDraw.Draw(view)
    lift = pos + 0.002 * nrm
    xy, z = orthographic(lift, eye, centre, half, S)
    px = np.clip(xy.astype(np.int64), 0, S - 1)
    visible = z <= rasterize_depth[px[:, 1], px[:, 0]] + 0.002
    is_c = np.zeros(len(pos), bool)
    is_c[contact_idx] = True
    for k in np.argsort(is_c, kind="stable"):  # contacts drawn last, on top
        r = (4 if is_c[k] else 2) * ss
        col = tuple(int(255 * c) for c in (CONTACT_RGB if is_c[k] else SITE_RGB))
        if not visible[k]:
            col = tuple(int(0.35 * c + 0.65 * 255) for c in col)
        x, y = xy[k]
        d.ellipse([x - r, y - r, x + r, y + r], fill=col)


def _scale_bar(draw, x0, y_bottom, size, half, font):
    """A bar of a round length (1, 2 or 5 × 10^k m) about a quarter of the view wide, bottom left."""
    target = 0.5 * half  # a quarter of the view width (2 * half)
    k = np.floor(np.log10(target))
    length = max(m * 10 ** k for m in (1, 2, 5) if m * 10 ** k <= target)
    px = length / (2 * half) * size
    y = y_bottom - 14
    draw.line([(x0 + 10, y), (x0 + 10 + px, y)], fill=(40, 40, 40), width=3)
    label = f"{length * 100:g} cm" if length >= 0.01 else f"{length * 1000:g} mm"
    draw.text((x0 + 14 + px, y - 7), label, fill=(40, 40, 40), font=font)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(8, size))
    except TypeError:  # Pillow < 10.1: one bitmap size only
        return ImageFont.load_default()


def hand_mesh(hand, q, wrist=None, rgba=HAND_RGBA, sections: int = 12):
    """The posed hand skin as one trimesh (capsules from ``trimesh.creation.capsule``), vertex-coloured."""
    import trimesh

    a, b, r = hand.capsules(np.asarray(q, np.float64), wrist)
    verts, faces, base = [], [], 0
    for ai, bi, ri in zip(a, b, r):
        axis = bi - ai
        L = float(np.linalg.norm(axis))
        tv, tf = _capsule_template(max(L, 1e-9), float(ri), int(sections))
        # trimesh's capsule is centred on the origin along +z; turn +z onto the axis and move to its middle
        T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / L if L > 1e-12 else [0.0, 0.0, 1.0])
        T[:3, 3] = 0.5 * (ai + bi)
        verts.append(tv @ T[:3, :3].T + T[:3, 3])
        faces.append(tf + base)
        base += len(tv)
    m = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    m.visual.vertex_colors = np.tile((np.asarray(rgba) * 255).astype(np.uint8), (len(m.vertices), 1))
    return m


def _capsule_template(height: float, radius: float, sections: int):
    """(vertices, faces) of ``trimesh.creation.capsule``, kept for the capsule's size: a hand's capsules are
    rigid, so the several hands of one scene (and every picture of a query) share them. The height is keyed
    to the nanometre (the same capsule's posed length differs by rounding from posture to posture)."""
    return _capsule_cached(int(round(height * 1e9)), radius, sections)


@functools.lru_cache(maxsize=512)
def _capsule_cached(height_nm: int, radius: float, sections: int):
    import trimesh

    cap = trimesh.creation.capsule(height=max(height_nm * 1e-9, 1e-9), radius=radius, count=[sections, sections])
    v, f = np.asarray(cap.vertices, np.float64), np.asarray(cap.faces, np.int64)
    v.flags.writeable = False
    f.flags.writeable = False
    return v, f


def export_glb(path, parts):
    """Write a GLB scene.

    Parameters
    ----------
    path : output .glb
    parts : sequence of (name, mesh, rgba): mesh a trimesh / ObjectRecord / (vertices, faces); rgba in [0, 1]
            (None keeps the mesh's own colours)
    """
    import trimesh

    scene = trimesh.Scene()
    for name, mesh, rgba in parts:
        if not isinstance(mesh, trimesh.Trimesh):
            v, f = _mesh_arrays(mesh)
            mesh = trimesh.Trimesh(v, f, process=False)
        else:
            mesh = mesh.copy()
        if rgba is not None:
            c = (np.asarray(rgba, np.float64) * 255).astype(np.uint8)
            mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(c, (len(mesh.vertices), 1)))
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(scene.export(file_type="glb"))
    log.info("wrote %s (%d parts)", path, len(parts))
    return path


def export_grasp_glb(path, hand, q, wrist=None, mesh=None, contacts=None, candidates=(), site_radius=0.003):
    """A GLB of the object, the posed hand and (optionally) more candidate hands.

    Parameters
    ----------
    q, wrist : the main hand's pose (``q`` may also be a list of (q, wrist, rgba) to draw only candidates)
    mesh : the object (object frame), or None
    contacts : site names or indices shown as small red spheres on the main hand
    candidates : sequence of (q, wrist, rgba), more hands in the same scene
    """
    import trimesh

    parts = []
    if mesh is not None:
        parts.append(("object", mesh, OBJECT_RGBA))
    hands = []
    if q is not None:
        hands.append((q, wrist, HAND_RGBA))
    hands.extend(candidates)
    for i, (hq, hw, rgba) in enumerate(hands):
        parts.append((f"hand_{i}", hand_mesh(hand, hq, hw, rgba), None))
    idx = _contact_indices(hand, contacts)
    if len(idx) and q is not None:
        pos = hand.sites(np.asarray(q, np.float64), wrist)[0][idx]
        ball = trimesh.creation.icosphere(subdivisions=1, radius=site_radius)
        spheres = trimesh.util.concatenate([ball.copy().apply_translation(p) for p in pos])
        parts.append(("contacts", spheres, (*CONTACT_RGB, 1.0)))
    return export_glb(path, parts)
