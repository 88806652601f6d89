"""Generated object families and the grasps planned on them.

A *family* is a parametric object people grasp (a bottle, a box, a mug, a pen...) whose sizes and
proportions are drawn over realistic ranges; :data:`FAMILIES` lists them with the density their mass is
computed from. :func:`make_object` builds object ``i`` of a family for a seed: the draw uses
``numpy.random.default_rng([seed, family number, i])``, so an object depends only on (seed, family, i), never
on which other objects are built or in what order, and the same seed gives the same vertices to the bit.

Meshes: metres, +z up, bounding-box centre at the origin, vertices rounded to 1 µm, every closed part
watertight and outward (a mug's handle and a tool's head are closed parts overlapping the body, as in
``datasets/paper17``), profiles resampled so that no triangle is a long sliver. Mass = the family's density ×
the volume of the union of the parts (overlaps measured on a 1.5 mm grid, :func:`union_volume`).

:func:`plan_grasps` lists the grasps to author on an object: a grasp type of the GRASP taxonomy
(:data:`grasplib.author.postures.GRASP_TYPES`), the posture that makes it, and an approach (target point,
palm direction, finger direction, aim) from the object's own parameters: side wraps at several azimuths and
heights, palm-down precision grasps from above, palm-up grasps from below, edge grasps of slabs and discs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from ..units import CM
from . import shapes as sh
from .postures import GRASP_TYPES, wrap_type

__all__ = ["FAMILIES", "GENERATOR", "GENERATOR_VERSION", "Family", "GeneratedObject", "ObjectMesh", "PlannedGrasp",
           "make_object", "plan_grasps", "union_volume"]

GENERATOR = "grasplib.author.families"
#: bumped whenever a family's shapes, ranges or plans change (recorded in every grasp's labels)
GENERATOR_VERSION = "1"
UP = np.array([0.0, 0.0, 1.0])
#: m, precision grasps from above aim this far below an object's top (the pads take the rim, not the lid)
PAD_DEPTH = 1.0 * CM
#: m, edge grasps of slabs aim the knuckles this far below the bottom face (the thumb then reaches the top)
EDGE_DROP = 0.5 * CM


@dataclass(frozen=True)
class Family:
    """A family: its number (part of every object's random stream), density (kg/m^3) and description."""

    name: str
    number: int
    density: float
    description: str


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("cylinder", 1, 700.0, "cans and jars: 3-12 cm diameter, 5-25 cm tall, filleted edges"),
    Family("bottle", 2, 600.0, "bottles: 4-10 cm body, shoulder, 1.8-3.6 cm neck and cap, 14-32 cm tall"),
    Family("box", 3, 300.0, "boxes from thin (1 cm) to cubic, 3-25 cm sides, rounded edges"),
    Family("sphere", 4, 450.0, "balls: 3-12 cm diameter"),
    Family("ellipsoid", 5, 900.0, "fruit-like ellipsoids: 3-16 cm axes, ratios up to 2.5"),
    Family("tool", 6, 700.0, "tapered handles 10-22 cm long, 2-4.5 cm thick, with a head (hammer, mallet) or "
                             "a shaft (screwdriver), lying along x"),
    Family("mug", 7, 1400.0, "mugs (6-10 cm, 7-12 cm tall; an open cup, its wall modelled) and jugs (9-14 cm, "
                           "15-24 cm tall, closed) with a handle"),
    Family("disc", 8, 900.0, "plates (15-27 cm, 1.5-2.5 cm thick) and discs or lids (4-12 cm, 0.6-2 cm)"),
    Family("rod", 9, 800.0, "pens, rods and sticks: 0.7-2 cm diameter, 12-30 cm long, lying along x"),
    Family("ring", 10, 900.0, "rings and rolls lying flat: 4-12 cm across, 1-2.4 cm thick tube"),
)}


@dataclass
class GeneratedObject:
    """One generated object: its mesh, size parameters (m) and mass."""

    name: str
    family: str
    index: int
    mesh: trimesh.Trimesh
    size: dict  #: the drawn parameters, metres
    mass: float  #: kg, density × union volume
    volume: float  #: m^3 (the union of the parts)

    @property
    def extents(self) -> np.ndarray:
        return np.asarray(self.mesh.extents, np.float64)

    def size_label(self) -> str:
        """``size:<x>x<y>x<z>mm``, the bounding box in whole millimetres."""
        return "size:" + "x".join(str(int(round(1e3 * e))) for e in self.extents) + "mm"


# ---------------------------------------------------------------------------------------------------------
# shape helpers
# ---------------------------------------------------------------------------------------------------------

def _resample(profile: np.ndarray, step: float) -> np.ndarray:
    """A lathe profile with extra points so that no segment is longer than ``step`` (m)."""
    out = [profile[0]]
    for a, b in zip(profile[:-1], profile[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.extend(a + t * (b - a))
    return np.asarray(out)


def _lathe(profile, step: float = 0.8 * CM, n: int | None = None, r_max: float | None = None):
    prof = _resample(np.asarray(profile, np.float64), step)
    r = float(np.max(prof[:, 0])) if r_max is None else r_max
    n = n or int(np.clip(np.ceil(2 * np.pi * r / step), 24, 96))
    return sh.lathe(prof, n=n)


def _rounded_box(lx, ly, lz, fillet):
    """A box with rounded vertical edges and filleted top and bottom (a loft of superellipses)."""
    p = float(np.clip(2.0 * min(lx, ly) / max(2 * fillet, 1e-3), 4.0, 24.0))
    hz, r = lz / 2, min(fillet, 0.45 * lz)
    t = np.linspace(0, np.pi / 2, 4)
    zs = np.concatenate([-hz + r - r * np.cos(t), hz - r + r * np.sin(t)])
    inset = np.concatenate([r - r * np.sin(t), r - r * np.cos(t)])
    n = int(np.clip(np.ceil(2 * (lx + ly) / (0.8 * CM)), 32, 96))
    return sh.loft(zs, lx / 2 - inset, ly / 2 - inset, p=p, n=n)


def _ellipsoid(a, b, c):
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    m.apply_scale([a, b, c])
    return m


def _torus(major, minor):
    n_major = int(np.clip(np.ceil(2 * np.pi * major / (0.6 * CM)), 24, 72))
    n_minor = int(np.clip(np.ceil(2 * np.pi * minor / (0.4 * CM)), 12, 24))
    t = np.linspace(0, 2 * np.pi, n_major, endpoint=False)
    path = np.stack([major * np.cos(t), major * np.sin(t), np.zeros_like(t)], 1)
    # a closed tube: rings around the path, joined end to start (no caps)
    radial = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], 1)
    s = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)
    rings = path[:, None] + minor * (np.cos(s)[None, :, None] * radial[:, None] + np.sin(s)[None, :, None] * UP)
    k, n = rings.shape[:2]
    i = np.arange(k)[:, None] * n
    j = np.arange(n)[None, :]
    a, b = (i + j).ravel(), (i + (j + 1) % n).ravel()
    c, d = (a + n) % (k * n), (b + n) % (k * n)
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    mesh = trimesh.Trimesh(rings.reshape(-1, 3), faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _finish(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Centred on its bounding box, vertices rounded to 1 µm (stable bytes), outward."""
    m = sh.centred(mesh)
    v = np.round(np.asarray(m.vertices, np.float64), 6) + 0.0
    out = trimesh.Trimesh(v, np.asarray(m.faces, np.int64), process=False)
    return out


def union_volume(parts: list, cell: float = 0.0015) -> float:
    """Volume (m^3) of the union of closed parts: the sum of their volumes less their pairwise overlaps, each
    overlap counted on a ``cell`` grid over the two parts' common bounding box (exact signed distances)."""
    from grasplib.proximity import SurfaceQuery

    vol = float(sum(p.volume for p in parts))
    for i in range(len(parts)):
        for j in range(i + 1, len(parts)):
            lo = np.maximum(parts[i].bounds[0], parts[j].bounds[0])
            hi = np.minimum(parts[i].bounds[1], parts[j].bounds[1])
            if np.any(hi <= lo):
                continue
            axes = [np.arange(a + cell / 2, b, cell) for a, b in zip(lo, hi)]
            g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            if not len(g):
                continue
            inside = (SurfaceQuery(parts[i]).signed_distance(g) < 0) & (SurfaceQuery(parts[j]).signed_distance(g) < 0)
            vol -= float(inside.sum()) * cell ** 3
    return vol


# ---------------------------------------------------------------------------------------------------------
# the families
# ---------------------------------------------------------------------------------------------------------

def _make_cylinder(rng):
    d = rng.uniform(3, 12) * CM
    h = float(np.clip(rng.uniform(0.8, 3.0) * d, 5 * CM, 25 * CM))
    fillet = min(0.3 * d, rng.uniform(0.2, 0.8) * CM)
    prof = np.vstack([[[0, 0]], sh.rounded_profile(0, h, d / 2, fillet), [[0, h]]])
    return [_lathe(prof)], {"diameter": d, "height": h}


def _make_bottle(rng):
    d = rng.uniform(4, 10) * CM
    hb = rng.uniform(1.3, 2.6) * d + 3 * CM
    dn = rng.uniform(1.8, min(3.6, 0.6 * d / CM)) * CM
    hs, hn = rng.uniform(2, 5) * CM, rng.uniform(1, 4) * CM
    cap = rng.uniform(1.0, 2.5) * CM
    prof = sh.bottle_profile(d / 2, hb, dn / 2, hs, hn, dn / 2 + 0.1 * CM, cap, fillet=min(0.25 * d, 1.0 * CM))
    return [_lathe(prof)], {"diameter": d, "height": hb + hs + hn + cap, "neck": dn, "body_height": hb}


def _make_box(rng):
    a = rng.uniform(3, 25) * CM
    b = rng.uniform(max(2 * CM, 0.15 * a), a)
    c = float(np.exp(rng.uniform(np.log(1 * CM), np.log(max(1.1 * CM, b)))))
    dims = [a, b, c]
    order = rng.permutation(3) if rng.uniform() < 0.35 else np.array([0, 1, 2])  # some stand on an end
    lx, ly, lz = (dims[k] for k in order)
    fillet = min(0.25 * min(dims), rng.uniform(0.1, 0.6) * CM)
    return [_rounded_box(lx, ly, lz, fillet)], {"x": lx, "y": ly, "z": lz}


def _make_sphere(rng):
    d = rng.uniform(3, 12) * CM
    return [sh.sphere(d)], {"diameter": d}


def _make_ellipsoid(rng):
    a = rng.uniform(1.5, 8) * CM
    b = a * rng.uniform(0.6, 1.0)
    c = float(np.clip(a * rng.uniform(0.6, 2.5), 1.5 * CM, 8 * CM))
    return [_ellipsoid(a, b, c)], {"x": 2 * a, "y": 2 * b, "z": 2 * c}


def _make_tool(rng):
    length = rng.uniform(10, 22) * CM
    d = rng.uniform(2, 4.5) * CM
    taper = rng.uniform(0.7, 1.15)
    z = np.linspace(0, length, 12)
    r = d / 2 * (taper + (1 - taper) * z / length) * (1 + 0.06 * np.sin(np.pi * z / length))
    prof = np.vstack([[[0, 0]], np.stack([r, z], 1), [[0, length]]])
    handle = _lathe(prof)
    kind = ["hammer", "mallet", "screwdriver"][int(rng.integers(3))]
    if kind == "hammer":
        hx, hy, hz = rng.uniform(8, 14) * CM, rng.uniform(2, 3.2) * CM, rng.uniform(2, 3.2) * CM
        head = _rounded_box(hx, hy, hz, 0.3 * CM)
        head.apply_translation([0, 0, length + hz / 2 - 0.5 * CM])
    elif kind == "mallet":
        hd, hl = rng.uniform(4, 7) * CM, rng.uniform(7, 12) * CM
        head = _lathe(np.vstack([[[0, -hl / 2]], sh.rounded_profile(-hl / 2, hl / 2, hd / 2, 0.4 * CM)[1:-1],
                                 [[0, hl / 2]]]))
        head.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        head.apply_translation([0, 0, length + hd / 2 - 0.5 * CM])
    else:
        sd, sl = rng.uniform(0.5, 0.9) * CM, rng.uniform(6, 14) * CM
        head = _lathe(np.array([[0, length - 1 * CM], [sd / 2, length - 1 * CM], [sd / 2, length + sl],
                                [0, length + sl]]), step=0.5 * CM)
    parts = []
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])  # the handle axis z -> x
    for p in (handle, head):
        p.apply_transform(rot)
        parts.append(p)
    return parts, {"kind": kind, "length": length, "diameter": d, "taper": taper}


def _make_mug(rng):
    if rng.uniform() < 0.65:
        d, h = rng.uniform(6, 10) * CM, rng.uniform(7, 12) * CM
        body = _lathe(sh.cup_profile(d / 2, h, rng.uniform(0.4, 0.7) * CM, min(0.8 * CM, 0.2 * d)))
        span = rng.uniform(0.55, 0.8) * h
        reach = rng.uniform(2.2, 3.2) * CM
        handle = sh.cup_handle(d / 2, h / 2, span, reach, rng.uniform(0.45, 0.65) * CM, rng.uniform(0.7, 1.0) * CM)
        kind = "mug"
    else:
        d, hb = rng.uniform(9, 14) * CM, rng.uniform(10, 16) * CM
        prof = sh.bottle_profile(d / 2, hb, rng.uniform(1.6, 2.4) * CM, rng.uniform(3, 5) * CM,
                                 rng.uniform(1, 2) * CM, rng.uniform(1.8, 2.6) * CM, 1.2 * CM,
                                 fillet=1.2 * CM)
        body = _lathe(prof)
        h = float(prof[:, 1].max())
        reach = rng.uniform(2.8, 3.8) * CM
        handle = sh.cup_handle(d / 2 - 0.5 * CM, 0.6 * h, rng.uniform(0.35, 0.5) * h, reach,
                               rng.uniform(0.6, 0.8) * CM, rng.uniform(0.9, 1.2) * CM)
        kind = "jug"
    return [body, handle], {"kind": kind, "diameter": d, "height": h, "handle_reach": reach}


def _make_disc(rng):
    if rng.uniform() < 0.5:
        d, t, kind = rng.uniform(15, 27) * CM, rng.uniform(1.5, 2.5) * CM, "plate"
    else:
        d, t, kind = rng.uniform(4, 12) * CM, rng.uniform(0.6, 2.0) * CM, "disc"
    prof = np.vstack([[[0, 0]], sh.rounded_profile(0, t, d / 2, min(0.4 * t, 0.5 * CM)), [[0, t]]])
    return [_lathe(prof, step=0.8 * CM)], {"kind": kind, "diameter": d, "thickness": t}


def _make_rod(rng):
    d, length = rng.uniform(0.7, 2.0) * CM, rng.uniform(12, 30) * CM
    prof = np.vstack([[[0, 0]], sh.rounded_profile(0, length, d / 2, 0.3 * d), [[0, length]]])
    m = _lathe(prof, step=0.5 * CM)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return [m], {"diameter": d, "length": length}


def _make_ring(rng):
    minor = rng.uniform(0.5, 1.2) * CM
    major = rng.uniform(max(1.5 * CM, 1.6 * minor), 4.8 * CM)
    return [_torus(major, minor)], {"major_radius": major, "minor_radius": minor}


_BUILDERS = {"cylinder": _make_cylinder, "bottle": _make_bottle, "box": _make_box, "sphere": _make_sphere,
             "ellipsoid": _make_ellipsoid, "tool": _make_tool, "mug": _make_mug, "disc": _make_disc,
             "rod": _make_rod, "ring": _make_ring}


def make_object(family: str, index: int, seed: int = 0) -> GeneratedObject:
    """Object ``index`` of ``family`` for ``seed`` (see the module docstring)."""
    fam = FAMILIES[family]
    rng = np.random.default_rng([int(seed), fam.number, int(index)])
    parts, size = _BUILDERS[family](rng)
    shift = -trimesh.util.concatenate(parts).bounds.mean(axis=0)
    for p in parts:
        p.apply_translation(shift)
    vol = union_volume(parts)
    mesh = _finish(sh.combine(*parts) if len(parts) > 1 else parts[0])
    size = {k: (round(float(v), 6) if isinstance(v, (float, np.floating)) else v) for k, v in size.items()}
    return GeneratedObject(name=f"{family}_{index:04d}", family=family, index=int(index), mesh=mesh, size=size,
                           mass=round(fam.density * vol, 6), volume=vol)


class ObjectMesh:
    """A picklable recipe for a generated object's mesh (a worker process builds it itself)."""

    def __init__(self, family: str, index: int, seed: int = 0):
        self.family, self.index, self.seed = family, int(index), int(seed)
        self.cache_id = f"{GENERATOR}/{GENERATOR_VERSION}/{family}/{self.index}/{self.seed}"

    def __call__(self) -> trimesh.Trimesh:
        return make_object(self.family, self.index, self.seed).mesh


# ---------------------------------------------------------------------------------------------------------
# grasp plans
# ---------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlannedGrasp:
    """A grasp to author: its type (:data:`GRASP_TYPES`), the approach, and a short name suffix."""

    suffix: str
    grasp_type: str
    point: tuple
    approach: tuple
    finger: tuple
    aim: object = "palm"
    labels: tuple = field(default=())

    @property
    def posture(self) -> str:
        return GRASP_TYPES[self.grasp_type].posture


def _r(v):
    return tuple(float(x) for x in np.round(np.asarray(v, np.float64), 5) + 0.0)


def _side(phi, tilt=20.0):
    """Palm toward the vertical axis from azimuth ``phi`` (deg), the fingers horizontal round it, tilted up."""
    p = np.radians(phi)
    a = np.array([-np.cos(p), -np.sin(p), 0.0])
    y = np.cross(a, UP)
    t = np.radians(tilt)
    return _r(a), _r(np.cos(t) * y + np.sin(t) * UP)


def _down(phi):
    """Palm down (approach -z), the fingers toward azimuth ``phi`` (deg)."""
    p = np.radians(phi)
    return (0.0, 0.0, -1.0), _r([np.cos(p), np.sin(p), 0.0])


def _upward(phi):
    """Palm up (approach +z), the fingers toward azimuth ``phi`` (deg)."""
    p = np.radians(phi)
    return (0.0, 0.0, 1.0), _r([np.cos(p), np.sin(p), 0.0])


def _g(suffix, gtype, point, af, aim="palm"):
    return PlannedGrasp(suffix, gtype, _r(point), af[0], af[1], aim)


def _vertical_body(obj, d, z_lo, z_hi, top, azimuths):
    """Wraps round a vertical body of diameter d between heights z_lo..z_hi, precision grasps on its top."""
    out = []
    w = wrap_type(d)
    if d <= 9.5 * CM:
        for k, phi in enumerate(azimuths):
            for j, z in enumerate(np.linspace(z_lo, z_hi, 2)):
                out.append(_g(f"wrap{k}{j}", w, (0, 0, z), _side(phi), "knuckles"))
        out.append(_g("thumbside", "adducted_thumb", (0, 0, 0.5 * (z_lo + z_hi)), _side(azimuths[0], 70.0),
                      "knuckles"))
    grip = top - PAD_DEPTH  # precision grasps take the top rim between the pads
    if d <= 4.5 * CM:
        out.append(_g("tripod", "tripod", (0, 0, grip), _down(azimuths[0] + 90), "pads"))
        out.append(_g("pinch2", "prismatic_2_finger", (0, 0, grip), _down(azimuths[1] + 90), "pads"))
    if d > 7 * CM:
        out.append(_g("sphere_top", "power_sphere", (0, 0, top), _down(azimuths[0] + 90)))
    return out


def plan_grasps(obj: GeneratedObject, rng: np.random.Generator | None = None) -> list[PlannedGrasp]:
    """The grasps to author on a generated object (deterministic: the azimuths come from ``rng``, by default
    one seeded by the object's name)."""
    if rng is None:
        rng = np.random.default_rng([FAMILIES[obj.family].number, obj.index, 7])
    base = float(rng.uniform(0, 360))
    az = [base, base + 120, base + 240]
    lo, hi = np.asarray(obj.mesh.bounds, np.float64)
    ex = hi - lo
    s = obj.size
    f = obj.family
    out: list[PlannedGrasp] = []
    if f in ("cylinder", "bottle"):
        d = s["diameter"]
        body_top = lo[2] + (s.get("body_height", s["height"]))
        out += _vertical_body(obj, d, lo[2] + 0.3 * min(ex[2], body_top - lo[2]),
                              lo[2] + 0.7 * min(ex[2], body_top - lo[2]), hi[2], az + [base + 60])
        if f == "bottle":
            out.append(_g("neck", wrap_type(s["neck"]), (0, 0, hi[2] - 0.5 * (hi[2] - body_top)),
                          _side(az[1]), "knuckles"))
            out.append(_g("cap_tripod", "tripod", (0, 0, hi[2] - PAD_DEPTH), _down(az[2]), "pads"))
    elif f == "mug":
        d = s["diameter"]
        # the handle is on +x: wrap the body from the other side and the two flanks
        for k, phi in enumerate((180.0 + base % 60 - 30, 90.0, 270.0, 135.0, 225.0)):
            out.append(_g(f"wrap{k}", wrap_type(d), (0, 0, lo[2] + 0.45 * ex[2]), _side(phi), "knuckles"))
        out.append(_g("handle", "medium_wrap", (hi[0] - 0.4 * s["handle_reach"], 0, lo[2] + 0.55 * ex[2]),
                      _side(0.0, 75.0), "knuckles"))
        out.append(_g("top", "power_sphere", (lo[0] + d / 2, 0, hi[2]), _down(180.0)))
    elif f == "box":
        dims = {0: ex[0], 1: ex[1]}
        for axis in (0, 1):
            w = dims[1 - axis]  # wrap across the other horizontal dimension
            if w <= 9 * CM and ex[2] >= 3 * CM:
                phi = 0.0 if axis == 0 else 90.0
                for j, z in enumerate((0.35, 0.6)):
                    out.append(_g(f"wrap{axis}{j}", wrap_type(w), (0, 0, lo[2] + z * ex[2]),
                                  _side(phi + 180 * j), "knuckles"))
        if ex[2] <= 4.5 * CM:
            for k, phi in enumerate((0.0, 90.0, 180.0, 270.0)):
                p = np.radians(phi)
                edge = np.array([np.cos(p) * ex[0] / 2, np.sin(p) * ex[1] / 2, 0.0])
                edge = edge - 0.015 * np.array([np.cos(p), np.sin(p), 0])  # in from the edge (the palm stops at it)
                # the knuckles a little below the bottom face, so the thumb reaches over the top
                out.append(_g(f"edge{k}", "parallel_extension", edge + [0, 0, lo[2] - EDGE_DROP],
                              (_r([-np.cos(p), -np.sin(p), 0]), (0.0, 0.0, -1.0)), "knuckles"))
        if min(ex[0], ex[1]) <= 6 * CM:
            narrow = 90.0 if ex[1] < ex[0] else 0.0
            grip = hi[2] - min(PAD_DEPTH, 0.5 * ex[2])
            out.append(_g("tripod", "tripod", (0, 0, grip), _down(narrow + 90), "pads"))
            out.append(_g("pinch2", "prismatic_2_finger", (0, 0, grip), _down(narrow + 90), "pads"))
        if max(ex[0], ex[1]) <= 10 * CM:
            out.append(_g("top", "power_sphere", (0, 0, hi[2]), _down(az[0])))
    elif f in ("sphere", "ellipsoid"):
        d = float(np.max(ex[:2]))
        if d > 10.5 * CM:  # beyond the thumb's reach across the ball
            return out
        for k, phi in enumerate(az):
            out.append(_g(f"down{k}", "power_sphere", (0, 0, 0), _down(phi), "knuckles" if d < 6 * CM else "palm"))
        out.append(_g("up0", "power_sphere", (0, 0, 0), _upward(az[0]), "knuckles" if d < 6 * CM else "palm"))
        out.append(_g("side0", "power_sphere", (0, 0, 0), (_side(az[1])[0], (0.0, 0.0, 1.0))))
        if d <= 8 * CM:
            out.append(_g("prec0", "precision_sphere", (0, 0, 0.15 * ex[2]), _down(az[1]), "pads"))
            out.append(_g("prec1", "precision_sphere", (0, 0, 0.15 * ex[2]), _down(az[2]), "pads"))
        if d <= 4.5 * CM:
            out.append(_g("tripod", "tripod", (0, 0, 0.15 * ex[2]), _down(az[0]), "pads"))
        if f == "ellipsoid" and ex[2] > 1.3 * d:
            out.append(_g("wrap", wrap_type(d), (0, 0, 0), _side(az[2]), "knuckles"))
    elif f == "tool":
        # the handle runs along x from lo[0]; its head (or shaft) is at the +x end
        length, d = s["length"], s["diameter"]
        for j, t in enumerate((0.35, 0.65)):
            x = lo[0] + t * length
            out.append(_g(f"down{j}", wrap_type(d), (x, 0, 0), ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)), "knuckles"))
            out.append(_g(f"side{j}", wrap_type(d), (x, 0, 0), ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0)), "knuckles"))
            out.append(_g(f"tool{j}", "light_tool", (x, 0, 0), ((0.0, 0.0, -1.0), _r([0.7, 0.7, 0])), "knuckles"))
        out.append(_g("up", wrap_type(d), (lo[0] + 0.5 * length, 0, 0), ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
                      "knuckles"))
    elif f == "disc":
        d, t = s["diameter"], s["thickness"]
        for k, phi in enumerate(az + [base + 60, base + 180, base + 300]):
            p = np.radians(phi)
            edge = np.array([np.cos(p), np.sin(p), 0.0]) * (d / 2 - 0.015)
            out.append(_g(f"edge{k}", "parallel_extension", edge + [0, 0, lo[2] - EDGE_DROP],
                          (_r([-np.cos(p), -np.sin(p), 0]), (0.0, 0.0, -1.0)), "knuckles"))
        if d <= 4.5 * CM:
            out.append(_g("tripod", "tripod", (0, 0, 0), _down(az[2]), "pads"))
    elif f == "rod":
        length, d = s["length"], s["diameter"]
        # lying diagonally in an upturned palm, the thumb along it (a remote, a pen held to write), or palm down
        for j, t in enumerate((0.35, 0.5, 0.65)):
            x = lo[0] + t * length
            out.append(_g(f"thumb{j}", "adducted_thumb", (x, 0, 0), ((0.0, 0.0, 1.0), _r([0.7, (-1) ** j * 0.7, 0])),
                          "palm"))
        out.append(_g("thumb_down", "adducted_thumb", (0, 0, 0), ((0.0, 0.0, -1.0), _r([0.7, 0.7, 0])), "palm"))
        if d >= 1.5 * CM:
            out.append(_g("wrap", "small_diameter", (0, 0, 0), ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)), "knuckles"))
        # precision grasps from above: the fingers across the rod, which lies in the pads-thumb aperture
        out.append(_g("pinch2", "prismatic_2_finger", (0, 0, 0), ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)), "pads"))
        out.append(_g("tripod", "tripod", (lo[0] + 0.35 * length, 0, 0), ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
                      "pads"))
    elif f == "ring":
        major = s["major_radius"]
        for k, phi in enumerate(az[:2]):
            p = np.radians(phi)
            out.append(_g(f"rim{k}", "small_diameter", (major * np.cos(p), major * np.sin(p), 0),
                          (_r([-np.cos(p), -np.sin(p), 0]), (0.0, 0.0, -1.0)), "knuckles"))
        out.append(_g("tripod", "tripod", (major, 0, 0), _down(0.0), "pads"))
        if 2 * (major + s["minor_radius"]) > 7 * CM:
            out.append(_g("top", "power_sphere", (0, 0, hi[2]), _down(az[2])))
    return out
