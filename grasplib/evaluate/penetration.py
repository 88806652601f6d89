"""Whole-hand penetration, measured both ways, and the object points touching the hand.

1. **Object inside the hand**: a deterministic grid of object surface points (every surface point within
   ``Params.eval_surface_spacing`` of one, plus the vertices; :func:`~.surface.surface_grid_points`) against
   every capsule: the grid point's signed distance to the hand skin is ``distance to the capsule's axis
   segment − radius`` (minimum over capsules), its depth the negative of that. This is what finds a thin
   wall or a rim passing *between* skin samples (a bowl wall through the fingers).
2. **Hand inside the object**: points along every capsule's axis (at most ``Params.eval_skin_spacing``
   apart) and their exact signed distance ``sd`` to the mesh (:class:`~grasplib.proximity.SurfaceQuery`,
   pseudo-normal sign); depth of the capsule's skin there ``radius − sd``. Where the axis is inside the
   object this is the depth of the deepest skin point for a locally flat surface (an upper bound: sd is
   1-Lipschitz), which test 1 cannot see once the surface has left the capsule (a finger buried deep).
   Where the axis is outside, ``radius − sd`` never exceeds test 1's exact value, so taking the larger of
   the two never double counts.

The grasp's penetration is the larger of the two maxima, clipped at 0 (metres).
"""
from __future__ import annotations

import numpy as np

from ..geometry import segment_distance

__all__ = ["axis_depth", "grid_skin_distance", "solid_intersection_volume"]


def _runs(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For run lengths ``n`` (k,): the run of each of the ``n.sum()`` entries and its position in the run."""
    run = np.repeat(np.arange(len(n)), n)
    return run, np.arange(len(run)) - np.repeat(np.cumsum(n) - n, n)


def grid_skin_distance(es, a: np.ndarray, b: np.ndarray, r: np.ndarray, reach: float):
    """Object grid points within ``reach`` of the hand skin, with their signed distance to it.

    Parameters
    ----------
    es : :class:`~grasplib.evaluate.surface.EvalSurface`
    a, b : (C, 3) capsule axis ends, object frame, metres
    r : (C,) radii, metres
    reach : metres (>= 0)

    Returns
    -------
    idx : (n,) int64 grid point indices, ascending
    s : (n,) metres, signed distance to the skin (negative: inside the hand), ``<= reach``
    capsule : (n,) int64, the capsule attaining it (the first, lowest, on ties)
    """
    # candidates: per capsule the points of the grid's cubes that can hold a point within reach of its skin
    # (cube centre within r + reach + the cube's half diagonal of the axis: distance is 1-Lipschitz), all in
    # arrays; every (capsule, point) pair with distance <= reach is among them, once, and the result depends
    # on those pairs only, so it is the same whatever the cube edge
    cells = es.cells
    h, lo, dims = cells.h, cells.lo, cells.dims
    rr = r + reach
    c0 = np.maximum(np.floor((np.minimum(a, b) - rr[:, None] - lo) / h).astype(np.int64), 0)
    c1 = np.minimum(np.floor((np.maximum(a, b) + rr[:, None] - lo) / h).astype(np.int64), dims - 1)
    ext = np.maximum(c1 - c0 + 1, 0)
    ccap, j = _runs(np.prod(ext, axis=1))
    ez = ext[ccap, 2]
    eyz = ext[ccap, 1] * ez
    cell = np.column_stack([j // eyz, (j % eyz) // ez, j % ez]) + c0[ccap]
    flat = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    first, count = cells.start[flat], cells.start[flat + 1] - cells.start[flat]
    near = count > 0
    ccap, cell, first, count = ccap[near], cell[near], first[near], count[near]
    # (1 + 1e-9): round-off of the centre's distance; a few extra candidates change nothing
    near = segment_distance(lo + (cell + 0.5) * h, a[ccap], b[ccap]) <= (rr[ccap] + 0.5 * np.sqrt(3.0) * h) * (1 + 1e-9)
    ccap, first, count = ccap[near], first[near], count[near]
    run, pos = _runs(count)
    idx = cells.order[first[run] + pos]
    cap = ccap[run]
    if len(idx) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    d = segment_distance(es.grid[idx], a[cap], b[cap]) - r[cap]
    ok = d <= reach
    idx, d, cap = idx[ok], d[ok], cap[ok]
    # per grid point its nearest capsule, the first (lowest) on ties: sorted by point then capsule, the first
    # entry of each point's run equal to the run's minimum
    o = np.argsort(idx * len(r) + cap)
    si, sd = idx[o], d[o]
    if len(si) == 0:
        return si, sd, cap[o]
    starts = np.flatnonzero(np.r_[True, si[1:] != si[:-1]])
    gid = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(si)]))
    hit = np.flatnonzero(sd == np.minimum.reduceat(sd, starts)[gid])
    sel = o[hit[np.r_[True, gid[hit][1:] != gid[hit][:-1]]]]
    return idx[sel], d[sel], cap[sel]


def axis_depth(es, a: np.ndarray, b: np.ndarray, r: np.ndarray, spacing: float) -> np.ndarray:
    """(C,) metres: per capsule, ``max(0, radius − sd)`` over points along its axis at most ``spacing``
    apart (ends included); sd exact below ``radius`` (farther points cannot penetrate)."""
    L = np.linalg.norm(b - a, axis=1)
    n = np.maximum(2, np.ceil(L / spacing).astype(np.int64) + 1)
    cap = np.repeat(np.arange(len(r)), n)
    t = np.concatenate([np.linspace(0.0, 1.0, k) for k in n])
    x = a[cap] + t[:, None] * (b - a)[cap]
    # an axis point certainly outside adds nothing to grid_skin_distance's exact depth (module docstring):
    # measure only those inside or too near the surface to tell
    side, _ = es.bounds.bounds(x)
    keep = side <= 0
    depth = np.zeros(len(r))
    if keep.any():
        sd = es.surface.signed_distance(x[keep], clip=float(r.max()) * 1.01)
        np.maximum.at(depth, cap[keep], r[cap[keep]] - sd)
    return np.maximum(depth, 0.0)


def solid_intersection_volume(hand, q, wrist, surface, pitch: float) -> float:
    """Volume of the intersection of the hand's solid capsules with the solid object, on a voxel grid.

    Voxel centres at ``pitch`` spacing over the box where the hand's capsules and the object overlap; a voxel
    counts when its centre is inside a capsule (``hand.skin_distance < 0``) and inside the object (exact
    signed distance ``< 0``, pseudo-normal sign: solid for a closed mesh, and for an open scan the side of the
    nearest surface piece). Volume = count × pitch³. Deterministic: the grid is anchored at multiples of
    ``pitch`` in the object frame.

    Parameters
    ----------
    hand : HandModel
        The hand.
    q : (21,) array_like
        Joint angles, rad.
    wrist : (4, 4) array_like
        Hand frame in the object frame.
    surface : SurfaceQuery or EvalSurface or trimesh.Trimesh
        The object, metres.
    pitch : float
        Voxel edge, metres (``Params.eval_voxel_pitch``).

    Returns
    -------
    float
        Volume, m³.
    """
    from ..proximity import SurfaceQuery

    sq = surface if isinstance(surface, SurfaceQuery) else getattr(surface, "surface", None) or SurfaceQuery(surface)
    a, b, r = hand.capsules(q, wrist)
    lo = np.maximum(np.min(np.minimum(a, b) - r[:, None], axis=0), sq.vertices.min(axis=0))
    hi = np.minimum(np.max(np.maximum(a, b) + r[:, None], axis=0), sq.vertices.max(axis=0))
    if np.any(hi <= lo):
        return 0.0
    i0 = np.floor(lo / pitch).astype(np.int64)
    i1 = np.ceil(hi / pitch).astype(np.int64)
    axes = [(np.arange(i0[k], i1[k] + 1) + 0.5) * pitch for k in range(3)]
    total = 0
    # slab by slab along x: bounded memory whatever the pitch
    for x in axes[0]:
        g = np.stack(np.meshgrid([x], axes[1], axes[2], indexing="ij"), -1).reshape(-1, 3)
        inside_hand = segment_distance(g[:, None, :], a[None], b[None]) - r[None] < 0
        g = g[inside_hand.any(axis=1)]
        if len(g):
            # only the sign matters: clip lets far points take it from the flood-filled side grid
            total += int(np.count_nonzero(sq.signed_distance(g, clip=pitch) < 0))
    return total * pitch ** 3
