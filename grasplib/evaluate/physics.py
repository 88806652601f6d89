"""A physics hold test in MuJoCo: does the object stay in the hand under gravity from each task direction?

Protocol (every number a ``Params`` field, written into ``grasplib evaluate``'s output; docs/evaluate.md):

- **Hand**: kinematic, frozen at the grasp: its collision capsules are static geoms in the object frame (no
  kinematic tree). A real hand squeezes; a frozen one only touches, so every capsule whose skin is within
  ``contact_threshold`` of the object is first moved along its contact's push direction (the mean inward
  normal of the object points it touches) until it overlaps the simulated shape (the convex pieces) by
  ``eval_sim_squeeze`` (capsules already deeper stay put). With MuJoCo's soft contacts that overlap is the
  grip.
- **Object**: a free body, collision geometry a convex decomposition of the mesh (V-HACD via ``vhacdx``,
  synchronous so deterministic; cached by mesh hash under the user cache dir, see :func:`cache_dir`),
  ``eval_sim_hulls`` pieces at most at ``eval_sim_resolution`` voxels, both doubled (up to
  ``eval_sim_max_hulls`` pieces) while the pieces swallow more of the hand than the mesh does (a handle's
  hole bridged by a hull would put the fingers inside it); its ``mass`` (kg) and the inertia of the solid mesh
  at uniform density (of its convex hull when the mesh is open).
- **Contacts**: Coulomb friction ``eval_friction`` (elliptic cones), torsional friction
  ``eval_sim_torsion`` (m; a soft fingertip), ``multiccd`` on, ``solref`` time constant
  ``eval_sim_timeconst`` (s).
- **Run**: one simulation per task direction ``d`` (unit, the direction of the force the hand must supply,
  e.g. "up" for hold): gravity ``−gravity·d``, ``eval_sim_steps`` steps of ``eval_sim_timestep`` s from rest.
- **Result**: per direction the object's translation (mm, its centre of mass) and rotation (degrees) at the
  end; success when every direction keeps them under ``eval_sim_max_translation`` and
  ``eval_sim_max_rotation``. A run stops early (checked every 50 steps) once the object is 5× the
  translation limit away: it has dropped, and the figure reported is where it was then.

MuJoCo is deterministic for a given model and initial state on one machine, so the same grasp gives the
same numbers on every run. ``mujoco`` and ``vhacdx`` are the optional extra ``sim``
(``pip install 'grasplib[sim]'``); without them :class:`~grasplib.errors.GrasplibError` says so in a line.
"""
from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GrasplibError
from ..params import DEFAULT, Params

log = logging.getLogger(__name__)

__all__ = [
    "HoldResult",
    "SimulationError",
    "cache_dir",
    "convex_decomposition",
    "hold_test",
    "hold_test_capsules",
    "task_directions",
]

DECOMP_VERSION = 1  # bump when the decomposition settings or file layout change


class SimulationError(GrasplibError):
    """The physics hold test cannot run (missing optional dependency, bad input)."""


def _require_sim():
    try:
        import mujoco  # noqa: F401
        import vhacdx  # noqa: F401
    except ImportError as e:
        raise SimulationError(f"the physics hold test needs the optional extra 'sim' (mujoco, vhacdx): "
                              f"pip install 'grasplib[sim]' ({e.name} is not installed)") from None


def cache_dir() -> Path:
    """Where convex decompositions are cached: ``$GRASPLIB_CACHE``, else ``$XDG_CACHE_HOME/grasplib``, else
    ``~/.cache/grasplib`` (a ``decompositions/`` folder inside)."""
    from ..cache import cache_root

    return cache_root() / "decompositions"


def _mesh_hash(vertices, faces, hulls: int, resolution: int) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, np.int64).tobytes())
    h.update(f"v{DECOMP_VERSION}:{hulls}:{resolution}".encode())
    return h.hexdigest()[:24]


def convex_decomposition(mesh, params: Params = DEFAULT, hulls: int | None = None,
                         resolution: int | None = None) -> list:
    """Convex pieces ``[(vertices (k, 3), faces (f, 3)), ...]`` of a mesh (metres), V-HACD, cached on disk.

    ``hulls``: the most pieces (default ``params.eval_sim_hulls``); ``resolution``: V-HACD's voxel count
    (default ``params.eval_sim_resolution``). The cache key is a hash of the vertex and face arrays and the
    settings; a damaged cache file is rebuilt.
    """
    _require_sim()
    import vhacdx

    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    hulls = int(params.eval_sim_hulls if hulls is None else hulls)
    resolution = int(params.eval_sim_resolution if resolution is None else resolution)
    key = _mesh_hash(v, f, hulls, resolution)
    path = cache_dir() / f"{key}.npz"
    if path.is_file():
        try:
            with np.load(path) as z:
                n = int(z["n"])
                return [(z[f"v{i}"], z[f"f{i}"]) for i in range(n) if _solid(z[f"v{i}"])]
        except (OSError, KeyError, ValueError) as e:
            log.warning("decomposition cache %s unreadable (%s): rebuilding", path, e)
    out = vhacdx.compute_vhacd(v, f.astype(np.uint32), maxConvexHulls=hulls, resolution=resolution,
                               asyncACD=False, maxNumVerticesPerCH=32)
    parts = [(np.asarray(hv, np.float64), np.asarray(hf, np.int64).reshape(-1, 3)) for hv, hf in out]
    parts = [p for p in parts if _solid(p[0])]
    if not parts:  # a flat or degenerate mesh: its convex hull is the best we have
        import trimesh

        hull = trimesh.Trimesh(v, f, process=False).convex_hull
        parts = [(np.asarray(hull.vertices), np.asarray(hull.faces))]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, n=len(parts), **{f"v{i}": p[0] for i, p in enumerate(parts)},
                 **{f"f{i}": p[1] for i, p in enumerate(parts)})
        os.replace(tmp, path)
    except OSError as e:  # a read-only home must not stop the test
        log.warning("cannot cache the decomposition in %s: %s", path.parent, e)
    return parts


def _solid(v: np.ndarray) -> bool:
    """A piece with volume: MuJoCo refuses coplanar hulls (a sliver V-HACD can return)."""
    if len(v) < 4:
        return False
    sv = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
    return bool(sv[-1] > 1e-3 * max(sv[0], 1e-12))


def decomposition_mesh(parts):
    """The convex pieces as one trimesh (their surfaces concatenated), for distances to the simulated shape."""
    import trimesh

    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return trimesh.Trimesh(np.concatenate(vs), np.concatenate(fs), process=False)


def mass_properties(mesh, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """(centre of mass (3,), inertia tensor (3, 3) about it, kg·m²) of the solid at uniform density;
    the convex hull's when the mesh is not a closed solid."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)
    if not (m.is_watertight and m.volume > 1e-12):
        m = m.convex_hull
    vol = float(m.volume)
    m.density = mass / vol
    return np.asarray(m.center_mass, np.float64), np.asarray(m.moment_inertia, np.float64)


def task_directions(task) -> np.ndarray:
    """(t, 3) unit directions of the forces a task asks the hand to apply (pure torques are skipped)."""
    f = np.asarray(task.wrenches, np.float64)[:, :3]
    n = np.linalg.norm(f, axis=1)
    return f[n > 0] / n[n > 0, None]


@dataclass(frozen=True)
class HoldResult:
    """The hold test of one grasp.

    Attributes
    ----------
    directions : (t, 3) unit task directions (gravity was minus each)
    translation_mm : (t,) object centre-of-mass displacement at the end, mm
    rotation_deg : (t,) object rotation at the end, degrees
    held : (t,) bool, within both thresholds
    success : all directions held
    squeezed : capsules moved for the grip
    protocol : the settings (steps, timestep, thresholds, friction, squeeze, hulls)
    n_hulls : convex pieces of the decomposition used
    hull_depth_mm : deepest object-in-hand penetration of those pieces before the squeeze
    """

    directions: np.ndarray
    translation_mm: np.ndarray
    rotation_deg: np.ndarray
    held: np.ndarray
    success: bool
    squeezed: int
    protocol: dict
    n_hulls: int = 0
    hull_depth_mm: float = 0.0

    def __repr__(self) -> str:
        return (f"HoldResult({'held' if self.success else 'dropped'}: max {self.translation_mm.max():.1f} mm, "
                f"{self.rotation_deg.max():.1f} deg over {len(self.held)} directions)")


def protocol(params: Params) -> dict:
    """The physics protocol as written into evaluate's outputs."""
    return {"engine": "mujoco", "steps": int(params.eval_sim_steps), "timestep_s": float(params.eval_sim_timestep),
            "gravity_m_s2": float(params.gravity), "friction": float(params.eval_friction),
            "torsional_friction_m": float(params.eval_sim_torsion), "squeeze_mm": params.eval_sim_squeeze * 1e3,
            "solref_timeconst_s": float(params.eval_sim_timeconst), "max_translation_mm":
            params.eval_sim_max_translation * 1e3, "max_rotation_deg": float(np.degrees(params.eval_sim_max_rotation)),
            "decomposition": f"V-HACD (vhacdx), {params.eval_sim_hulls} hulls at resolution "
                             f"{params.eval_sim_resolution}, both doubled up to {params.eval_sim_max_hulls} hulls "
                             f"until the hand penetrates the pieces at most the squeeze more than the mesh; "
                             f"cache {cache_dir()}",
            "impratio": float(params.eval_sim_impratio), "noslip_iterations": int(params.eval_sim_noslip),
            "hand": "capsules static at the grasp, touching ones squeezed into the object"}


def _fmt(a) -> str:
    return " ".join(f"{x:.9g}" for x in np.asarray(a, np.float64).ravel())


def _model_xml(a, b, r, parts, com, inertia, mass, params: Params) -> str:
    mu = float(params.eval_friction)
    friction = f"{mu:.6g} {params.eval_sim_torsion:.6g} 0.0001"
    solref = f"{params.eval_sim_timeconst:.6g} 1"
    assets = "\n".join(f'<mesh name="hull{i}" vertex="{_fmt(v)}"/>' for i, (v, _) in enumerate(parts))
    hand = "\n".join(f'<geom name="cap{i}" type="capsule" fromto="{_fmt(a[i])} {_fmt(b[i])}" size="{r[i]:.9g}" '
                     f'condim="4" friction="{friction}" solref="{solref}"/>' for i in range(len(r)))
    geoms = "\n".join(f'<geom type="mesh" mesh="hull{i}" condim="4" friction="{friction}" solref="{solref}" '
                      f'density="0"/>' for i in range(len(parts)))
    # inertia about the COM in the object frame, as MuJoCo's fullinertia (ixx iyy izz ixy ixz iyz)
    I = inertia
    full = f"{I[0, 0]:.9g} {I[1, 1]:.9g} {I[2, 2]:.9g} {I[0, 1]:.9g} {I[0, 2]:.9g} {I[1, 2]:.9g}"
    return f"""<mujoco model="grasplib-hold">
  <compiler angle="radian" boundmass="1e-6" boundinertia="1e-12"/>
  <option timestep="{params.eval_sim_timestep:.9g}" gravity="0 0 0" cone="elliptic"
          impratio="{params.eval_sim_impratio:.6g}" noslip_iterations="{int(params.eval_sim_noslip)}"
          integrator="implicitfast">
    <flag multiccd="enable"/>
  </option>
  <asset>
{assets}
  </asset>
  <worldbody>
{hand}
    <body name="object" pos="0 0 0">
      <freejoint name="free"/>
      <inertial pos="{_fmt(com)}" mass="{mass:.9g}" fullinertia="{full}"/>
{geoms}
    </body>
  </worldbody>
</mujoco>"""


def _squeeze(a, b, r, es, params: Params):
    """Move each touching capsule along its push direction so it overlaps the object by the squeeze."""
    from .penetration import grid_skin_distance

    idx, s, cap = grid_skin_distance(es, a, b, r, float(params.contact_threshold))
    a, b = a.copy(), b.copy()
    moved = 0
    nrm = es.grid_normal[idx]
    ok = np.isfinite(nrm[:, 0])
    for c in np.unique(cap[ok]):
        sel = ok & (cap == c)
        push = -nrm[sel].sum(axis=0)
        n = np.linalg.norm(push)
        if n == 0:
            continue
        gap = float(s[cap == c].min())  # skin-to-object distance, negative when already overlapping
        shift = gap + float(params.eval_sim_squeeze)
        if shift > 0:
            a[c] += shift * push / n
            b[c] += shift * push / n
            moved += 1
    return a, b, moved


def _object_depth(es, a, b, r, params: Params) -> float:
    from .penetration import grid_skin_distance

    _, s, _ = grid_skin_distance(es, a, b, r, 0.0)
    return float(max(0.0, -s.min())) if len(s) else 0.0


def _faithful_decomposition(a, b, r, mesh, params: Params):
    """The coarsest decomposition (``eval_sim_hulls`` pieces at ``eval_sim_resolution`` voxels, both
    doubled up to ``eval_sim_max_hulls`` pieces) whose pieces the hand at the grasp penetrates at most
    ``eval_sim_squeeze`` deeper than the mesh itself: a coarse decomposition bridges handles and gaps, and
    fingers inside a bridge would explode the test."""
    from .surface import eval_surface

    spacing = float(params.eval_surface_spacing)
    ref = _object_depth(eval_surface(mesh, spacing), a, b, r, params)
    n = int(params.eval_sim_hulls)
    while True:
        res = int(params.eval_sim_resolution) * n // int(params.eval_sim_hulls)
        parts = convex_decomposition(mesh, params, n, res)
        depth = _object_depth(eval_surface(decomposition_mesh(parts), spacing), a, b, r, params)
        if depth <= ref + float(params.eval_sim_squeeze) or n * 2 > int(params.eval_sim_max_hulls):
            if depth > ref + float(params.eval_sim_squeeze):
                log.warning("hold test: %d hulls still bridge the hand (%.1f mm deeper than the mesh)", n,
                            (depth - ref) * 1e3)
            return parts, n, depth
        n *= 2


def hold_test_capsules(a, b, r, mesh, mass: float, directions, params: Params = DEFAULT, *,
                       squeeze: bool = True) -> HoldResult:
    """The hold test for capsules ``a, b (C, 3), r (C,)`` (object frame, metres) around ``mesh``.

    Parameters
    ----------
    mesh : trimesh (metres, object frame)
    mass : kg (> 0)
    directions : (t, 3) task directions (gravity is minus each), object frame
    squeeze : move touching capsules into the object first (the protocol); False to simulate as given
    """
    _require_sim()
    import mujoco

    from .surface import eval_surface

    if not (mass > 0 and np.isfinite(mass)):
        raise SimulationError(f"the hold test needs the object's mass in kg (> 0), got {mass}")
    a = np.asarray(a, np.float64).reshape(-1, 3)
    b = np.asarray(b, np.float64).reshape(-1, 3)
    r = np.asarray(r, np.float64).reshape(-1)
    D = np.asarray(directions, np.float64).reshape(-1, 3)
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    moved = 0
    parts, n_hulls, hull_depth = _faithful_decomposition(a, b, r, mesh, params)
    if squeeze:
        # the grip is measured on the shape MuJoCo simulates (the hulls sit up to a voxel inside the mesh)
        es = eval_surface(decomposition_mesh(parts), float(params.eval_surface_spacing))
        a, b, moved = _squeeze(a, b, r, es, params)
    com, inertia = mass_properties(mesh, mass)
    model = mujoco.MjModel.from_xml_string(_model_xml(a, b, r, parts, com, inertia, mass, params))
    data = mujoco.MjData(model)
    trans, rot = np.zeros(len(D)), np.zeros(len(D))
    for i, d in enumerate(D):
        mujoco.mj_resetData(model, data)
        model.opt.gravity[:] = -float(params.gravity) * d
        mujoco.mj_forward(model, data)
        x0 = data.xipos[1].copy()  # the body's COM in the world (= object) frame
        gone = float(params.eval_sim_drop_factor) * float(params.eval_sim_max_translation)
        for k in range(int(params.eval_sim_steps)):
            mujoco.mj_step(model, data)
            # an object that far away has dropped: stop there (the rest is free fall)
            if k % 50 == 49 and np.linalg.norm(data.xipos[1] - x0) > gone:
                break
        trans[i] = float(np.linalg.norm(data.xipos[1] - x0)) * 1e3
        qw = float(np.clip(abs(data.qpos[3]), 0.0, 1.0))  # free joint quaternion [w, x, y, z]
        rot[i] = float(np.degrees(2.0 * np.arccos(qw)))
        if not np.all(np.isfinite(data.qpos)):
            trans[i], rot[i] = np.inf, 180.0
    held = (trans <= params.eval_sim_max_translation * 1e3) & (rot <= np.degrees(params.eval_sim_max_rotation))
    return HoldResult(D, trans, rot, held, bool(held.all()), moved, protocol(params), n_hulls, hull_depth * 1e3)


def hold_test(hand, q, wrist, mesh, mass: float, task="hold", params: Params = DEFAULT) -> HoldResult:
    """The hold test of a grasp (see the module docstring for the protocol).

    Parameters
    ----------
    hand : HandModel
    q : (21,) rad ; wrist : (4, 4) hand frame in the object frame
    mesh : trimesh of the object (metres)
    mass : kg
    task : a built-in task name or a :class:`~grasplib.tasks.Task` (its force directions), or (t, 3) directions
    """
    from ..tasks import Task, builtin_task

    if isinstance(task, str):
        D = task_directions(builtin_task(task, mass, params))
    elif isinstance(task, Task):
        D = task_directions(task)
    else:
        D = np.asarray(task, np.float64).reshape(-1, 3)
    a, b, r = hand.capsules(np.asarray(q, np.float64), np.asarray(wrist, np.float64))
    return hold_test_capsules(a, b, r, mesh, mass, D, params)
