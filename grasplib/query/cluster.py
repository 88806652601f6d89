"""Clustering (paper §8): k-means on the 9-D rotation vectors of a pose's surviving transforms.

The number of clusters is chosen by the Krzanowski-Lai index, KL(k) = |DIFF(k) / DIFF(k+1)| with
DIFF(k) = (k−1)^{2/p} W_{k−1} − k^{2/p} W_k, p = 9 and W_k the within-cluster sum of squares, over
``params.cluster_k`` (so W_1..W_{kmax+1} are computed). Poses with ``params.cluster_min_alignments`` or fewer
alignments are not clustered: every alignment goes on as its own candidate. A cluster's representative is
the member nearest (Euclidean, 9-D) the cluster's mean (algorithm.md A13).

k-means is k-means++ seeding plus Lloyd iterations with ``params.kmeans_n_init`` restarts, the best
inertia kept, all restarts run at once in numpy (:func:`grasplib.kmeans.kmeans`): ~1 ms a fit where sklearn's
``KMeans`` took ~10 ms plus ~10 ms of thread-pool set-up per call; ``backend="sklearn"`` keeps the latter
as the reference (tests check the two reach the same inertia).
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

from ..kmeans import kmeans as kmeans_numpy  # the one k-means (batched restarts)

log = logging.getLogger(__name__)


@dataclass
class Clustering:
    """Result of clustering one pose's transforms.

    Attributes
    ----------
    labels : (n,) int, cluster of each transform (each its own when not clustered)
    representatives : (c,) int, index of each cluster's representative transform
    sizes : (c,) int, members per cluster
    k : number of clusters chosen by KL (0 when not clustered)
    kl : dict k -> KL(k) for the candidate k (empty when not clustered)
    clustered : whether k-means ran
    """

    labels: np.ndarray
    representatives: np.ndarray
    sizes: np.ndarray
    k: int
    kl: dict
    clustered: bool


def rotation_vectors(transforms: np.ndarray) -> np.ndarray:
    """(n, 9) flattened rotation parts of (n, 4, 4) or (n, 3, 3) transforms (translation ignored)."""
    transforms = np.asarray(transforms, np.float64)
    return np.ascontiguousarray(transforms[:, :3, :3].reshape(len(transforms), 9))


#: k-means back ends: "numpy" (batched restarts, ~1 ms) or "sklearn" (the reference, ~10 ms a fit)
KMEANS_BACKENDS = ("numpy", "sklearn")


def _kmeans(X: np.ndarray, k: int, n_init: int, seed: int, backend: str = "numpy", max_iter: int = 100):
    """k-means of ``X`` (n, p) into ``k`` clusters, best of ``n_init`` seeded restarts.

    Returns labels (n,), centres (k, p) and the inertia (within-cluster sum of squares).
    """
    if backend == "sklearn":
        return _kmeans_sklearn(X, k, n_init, seed)
    if backend != "numpy":
        raise ValueError(f"unknown k-means backend {backend!r} (expected one of {KMEANS_BACKENDS})")
    return kmeans_numpy(X, k, n_init, np.random.default_rng(seed), max_iter)


def _kmeans_sklearn(X: np.ndarray, k: int, n_init: int, seed: int):
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    # one thread: sklearn's OpenMP threads spin-wait and slow down 50x when the 2 cores are busy elsewhere
    with warnings.catch_warnings(), threadpool_limits(1):
        # duplicate points make sklearn warn that it found fewer distinct clusters; W_k is still right
        warnings.simplefilter("ignore")
        km = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit(X)
    return km.labels_, km.cluster_centers_, float(km.inertia_)


def krzanowski_lai(W: dict, p: int, ks) -> dict:
    """KL(k) for each k in ``ks`` from within-cluster sums of squares ``W`` (k -> W_k, k from 1 to max+1).

    A zero DIFF(k+1) (no gain from one more cluster) gives ``inf`` unless DIFF(k) is zero too (then 0).
    """
    def diff(k):
        return (k - 1) ** (2.0 / p) * W[k - 1] - k ** (2.0 / p) * W[k]

    out = {}
    for k in ks:
        num, den = diff(k), diff(k + 1)
        if den == 0:
            out[k] = 0.0 if num == 0 else float("inf")
        else:
            out[k] = abs(num / den)
    return out


def cluster_transforms(transforms: np.ndarray, params, rng: np.random.Generator, backend: str = "numpy"
                       ) -> Clustering:
    """Cluster one pose's transforms by rotation and pick representatives.

    Parameters
    ----------
    transforms : (n, 4, 4) rigid transforms (or wrist poses) of one pose
    params : Params (cluster_min_alignments, cluster_k, kmeans_n_init)
    rng : generator; one integer drawn from it seeds every k-means run
    backend : "numpy" (default, batched restarts) or "sklearn" (the reference implementation)

    Returns
    -------
    Clustering
    """
    n = len(transforms)
    if n <= params.cluster_min_alignments or n == 0:
        idx = np.arange(n)
        return Clustering(idx.copy(), idx, np.ones(n, np.int64), 0, {}, False)
    X = rotation_vectors(transforms)
    ks = sorted(int(k) for k in params.cluster_k)
    kmax = ks[-1]
    seed = int(rng.integers(2**31 - 1))
    # k-means and KL on the first ``cluster_fit_max`` transforms when there are many (KL is a ratio of W's,
    # which scale with the sample size); every transform is then labelled by its nearest centre. The first,
    # not a random subsample: alignment lists its transforms best fit first, so the fitted set changes only
    # at its tail when a transform more or less is found (a random subsample changed it entirely)
    fit_max = int(params.cluster_fit_max)
    fit = X if n <= fit_max else X[:fit_max]
    W = {1: float(np.sum((fit - fit.mean(0)) ** 2))}
    fits = {}
    n_distinct = len(np.unique(np.round(fit, 9), axis=0))
    for k in range(2, kmax + 2):
        if k > n_distinct:  # more clusters than distinct rotations: every point its own centre
            W[k] = 0.0
            continue
        _, centres, inertia = _kmeans(fit, k, params.kmeans_n_init, seed, backend, int(params.kmeans_max_iter))
        W[k] = inertia
        fits[k] = centres
    kl = krzanowski_lai(W, 9, [k for k in ks if k >= 2])
    valid = [k for k in kl if k in fits]
    if not valid:  # fewer distinct rotations than the smallest k: one cluster
        centres = X.mean(0, keepdims=True)
        k = 1
    else:
        k = max(valid, key=lambda kk: (kl[kk], -kk))
        centres = fits[k]
    labels = np.argmin(((X[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    # the mean of each cluster's members (equal to the k-means centre when every transform was fitted)
    counts = np.bincount(labels, minlength=k)
    means = np.zeros((k, 9))
    np.add.at(means, labels, X)
    nonempty = counts > 0
    means[nonempty] /= counts[nonempty, None]
    centres = means
    d = np.linalg.norm(X - centres[labels], axis=1)
    order = np.lexsort((d, labels))
    _, first = np.unique(labels[order], return_index=True)
    reps = order[first]
    log.debug("clustered %d transforms into k=%d (KL %s)", n, k, kl)
    return Clustering(labels.astype(np.int64), reps.astype(np.int64), counts[labels[reps]].astype(np.int64),
                      int(k), kl, True)


#: clustering methods of the pipeline: "fit" (default, stable: :func:`cluster_by_fit`) or "kmeans" (the
#: paper's k-means with the Krzanowski-Lai k, :func:`cluster_transforms`)
CLUSTER_METHODS = ("fit", "kmeans")


def pose_distance(wrists: np.ndarray, other: np.ndarray, distance: float, angle: float) -> np.ndarray:
    """(n, m) scaled distance between wrist poses: ``max(|Δt| / distance, ∠(R1ᵀR2) / angle)``.

    So ``<= 1`` means within ``distance`` metres and ``angle`` radians of each other.
    """
    a = np.asarray(wrists, np.float64).reshape(-1, 4, 4)
    b = np.asarray(other, np.float64).reshape(-1, 4, 4)
    dt = np.linalg.norm(a[:, None, :3, 3] - b[None, :, :3, 3], axis=-1)
    tr = rotation_vectors(a) @ rotation_vectors(b).T  # trace(R1ᵀ R2) = Σ R1 ∘ R2
    ang = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    return np.maximum(dt / distance, ang / angle)


def cluster_by_fit(wrists: np.ndarray, fit: np.ndarray | None, params, lower: np.ndarray | None = None,
                   exact=None, tighten=None) -> Clustering:
    """Stable clustering of one pose's surviving alignments: the best-fitting ones, greedily.

    The alignment whose pose contacts fit the query surface best (smallest ``fit``: the pipeline's RMS
    distance of all the pose's contacts, moved, to the query's surface samples) leads the first cluster: its
    neighbours, the alignments whose wrist pose is within ``params.cluster_distance`` and
    ``params.cluster_angle`` of its own (:func:`pose_distance` <= 1), are its members and it represents them.
    The cluster is removed and the best-fitting of the rest leads the next, up to
    ``params.cluster_max_per_pose`` clusters.

    Why not the paper's k-means: the Krzanowski-Lai choice of k and the k-means partitions changed when one
    alignment more or less survived (the same mesh saved as PLY instead of OBJ: k = 3 against 4 and other
    representatives, measured on the cracker box), and so did the winner. The fit is a continuous function of
    the transform, so the best-fitting alignments stay the best when alignments are added or removed at the
    margins, and with other random samples the best fits are found near the same optima. A query containing
    the pose's own contacts keeps its exact match (fit ≈ 0) as the first representative; on the paper17 mug
    the densest clusters were flipped placements on the symmetric handle, the exact match's was the seventh.

    Only the leaders' fits decide anything, so the fits can be given lazily: ``fit=None``, ``lower`` (n,)
    lower bounds of the fits and ``exact(idx)`` returning the fits of the alignments ``idx``. An alignment
    is then measured only while its bound could still beat the best measured fit among those left: the
    leaders, and so the clusters, are those of the fits given in full (the bounds must be bounds in floating
    point too: the query's drop the exact distance term of the same sum). A second, tighter bound can be
    given as ``tighten(idx)``, asked for only where ``lower`` could still lead (the query's adds the
    deepest capsule-axis point, a field search of each alignment's ~130 axis points, to the free angle terms).

    Parameters
    ----------
    wrists : (n, 4, 4) wrist poses in the query frame of one pose's alignments
    fit : (n,) float, smaller is better (ties: the earlier alignment); None with ``lower`` and ``exact``
    params : Params (cluster_distance, cluster_angle, cluster_max_per_pose)
    lower : (n,) float, optional: lower bounds of the fits (with ``exact``)
    exact : callable, optional: ``exact(idx)`` -> (len(idx),) fits of the alignments ``idx`` (int array)
    tighten : callable, optional: ``tighten(idx)`` -> (len(idx),) bounds of the fits of ``idx``, between
        ``lower`` and the fits (with ``lower`` and ``exact``; asked once an alignment, before ``exact``)

    Returns
    -------
    Clustering (``k`` = clusters found, ``kl`` empty, ``clustered`` True when n > 0)
    """
    n = len(wrists)
    if n == 0:
        z = np.zeros(0, np.int64)
        return Clustering(z, z, z, 0, {}, False)
    if fit is None:
        return _cluster_by_lazy_fit(wrists, np.asarray(lower, np.float64), exact, params, tighten)
    # fit rounded to 1 nm: mirror-image placements on a symmetric mesh fit equally to rounding, and the tie
    # must go to the earlier alignment whatever the rounding of a moved query does
    order = np.argsort(np.round(np.asarray(fit, np.float64), 9), kind="stable")
    labels = np.full(n, -1, np.int64)
    reps, sizes = [], []
    left = np.ones(n, bool)
    for j in range(int(params.cluster_max_per_pose)):
        cand = order[left[order]]
        if not len(cand):
            break
        lead = int(cand[0])
        _take_cluster(lead, j, wrists, left, labels, reps, sizes, params)
    return Clustering(labels, np.array(reps, np.int64), np.array(sizes, np.int64), len(reps), {}, True)


def _take_cluster(lead: int, j: int, wrists: np.ndarray, left: np.ndarray, labels: np.ndarray, reps: list,
                  sizes: list, params) -> None:
    """Make the alignments still ``left`` within the cluster radius of ``lead`` cluster ``j`` (in place)."""
    d = pose_distance(wrists[lead], wrists, params.cluster_distance, params.cluster_angle)[0]
    members = np.flatnonzero((d <= 1.0) & left)
    labels[members] = j
    reps.append(lead)
    sizes.append(len(members))
    left[members] = False


#: alignments tightened or measured at first per leader search of the lazy :func:`cluster_by_fit` (each level
#: doubling after)
LAZY_FIT_BATCH = 16


def _cluster_by_lazy_fit(wrists: np.ndarray, lower: np.ndarray, exact, params, tighten=None) -> Clustering:
    """:func:`cluster_by_fit` with fits measured only where a leader may be (see its docstring).

    The leader is the alignment left with the smallest ``(round(fit, 9), index)``. Each alignment has a
    current bound: ``lower`` at first, then ``tighten``'s (when given), then its fit; since every bound is
    at most the fit, ``round(bound, 9) <= round(fit, 9)``. The alignments left with the smallest
    ``(round(bound, 9), index)`` keys move up a level, a batch at a time (doubling), until the smallest key
    left is a fit's: no other alignment can have a smaller one, so that alignment leads (the leader of the
    fits given in full).
    """
    n = len(wrists)
    key = np.round(lower, 9)  # each alignment's current key
    level = np.zeros(n, np.int8)  # 0: lower, 1: tighten's bound, 2: the fit
    if tighten is None:
        level[:] = 1
    idx = np.arange(n)
    labels = np.full(n, -1, np.int64)
    reps, sizes = [], []
    left = np.ones(n, bool)
    for j in range(int(params.cluster_max_per_pose)):
        if not left.any():
            break
        batch = [LAZY_FIT_BATCH] * 2  # of tightenings, of fits
        while True:
            done = np.flatnonzero((level == 2) & left)
            if len(done):
                b = int(np.lexsort((done, key[done]))[0])
                best = (float(key[done[b]]), int(done[b]))
                # alignments left that could still lead: key below the best fit's
                below = (key < best[0]) | ((key == best[0]) & (idx < best[1]))
                todo = np.flatnonzero(below & left & (level < 2))
            else:
                todo = np.flatnonzero(left)  # level < 2 for all of them
            if not len(todo):
                break
            # the level of the smallest key moves up (the leader's search one row at a time, by batches)
            lv = int(level[todo[np.lexsort((todo, key[todo]))[0]]])
            todo = todo[level[todo] == lv]
            if len(todo) > batch[lv]:  # the batch of smallest keys (which ones does not change the leader)
                todo = todo[np.argpartition(key[todo], batch[lv] - 1)[:batch[lv]]]
            key[todo] = np.round(tighten(todo) if lv == 0 else exact(todo), 9)
            level[todo] = lv + 1
            batch[lv] *= 2
        lead = best[1]
        _take_cluster(lead, j, wrists, left, labels, reps, sizes, params)
    return Clustering(labels, np.array(reps, np.int64), np.array(sizes, np.int64), len(reps), {}, True)


def near_copy(wrist: np.ndarray, joints: np.ndarray, seen_wrists: np.ndarray, seen_joints: list, params) -> int:
    """Index of the first of the poses ``seen`` of which a pose is a near-copy, or -1 (``params.align_skip_copies``).

    A near-copy has its wrist within ``params.align_copy_distance`` and ``params.align_copy_angle`` of the
    other's (:func:`pose_distance` <= 1) and every joint angle within ``params.align_copy_joint`` (the same
    number of joints); the caller compares only poses of the same object and hand, so both wrists are in the
    same object frame.

    Parameters
    ----------
    wrist : (4, 4) the pose's wrist in its object's frame (metres)
    joints : (d,) its joint angles, rad
    seen_wrists : (s, 4, 4) the wrists of the poses to compare with
    seen_joints : list of s (d_i,) joint angles, rad
    params : Params (align_copy_distance, align_copy_angle, align_copy_joint)

    Returns
    -------
    int
    """
    if not len(seen_joints):
        return -1
    close = pose_distance(wrist, seen_wrists, params.align_copy_distance, params.align_copy_angle)[0] <= 1.0
    q = np.asarray(joints, np.float64)
    for i in np.flatnonzero(close):
        other = np.asarray(seen_joints[i], np.float64)
        if other.shape == q.shape and np.all(np.abs(other - q) <= params.align_copy_joint):
            return int(i)
    return -1


def copy_groups(keys, wrists: np.ndarray, joint_offsets: np.ndarray, joint_angles: np.ndarray,
                params) -> np.ndarray:
    """The near-copy group of every library pose: the row of the first pose (in row order) it copies.

    Greedy in row order, like :func:`near_copy` applied to each pose against the group leaders before it: the
    first pose of a key leads a group; every later pose of that key that is a near-copy of it (wrist within
    ``params.align_copy_distance`` and ``params.align_copy_angle``, every joint within
    ``params.align_copy_joint``) joins it; the first pose left leads the next group, and so on. Leaders of one
    key are therefore never near-copies of each other. ``params.collapse_copies`` ranks only the leaders.

    Vectorised over the keys: each round takes every key's first pose not yet in a group as a leader and
    tests the key's other ungrouped poses against it, so the rounds are as many as the most leaders one key
    has (1-2 on a replica library, ~10 on the families library), each O(n).

    Parameters
    ----------
    keys : (n,) array_like of hashable: poses of different keys are never copies (the query's: the source
        object, its region and the hand, so both wrists are in one object frame and the joint vectors align)
    wrists : (n, 4, 4) wrist poses in their object's frame, metres
    joint_offsets : (n + 1,) int, joint_angles : (joint_offsets[-1],) rad: pose i's joints are
        ``joint_angles[joint_offsets[i]:joint_offsets[i + 1]]`` (ragged: hands may differ in DOF count)
    params : Params (align_copy_distance, align_copy_angle, align_copy_joint)

    Returns
    -------
    (n,) int64: ``leader[i]`` is the row of the leader of pose i's group (``leader[i] == i`` for a leader)
    """
    wrists = np.asarray(wrists, np.float64).reshape(-1, 4, 4)
    off = np.asarray(joint_offsets, np.int64)
    q = np.asarray(joint_angles, np.float64)
    n = len(wrists)
    leader = np.arange(n, dtype=np.int64)
    if n < 2:
        return leader
    dof = np.diff(off)
    # a key's poses grouped with their DOF count too: poses of one hand share it, so this splits nothing real
    # and makes the joint vectors of a group comparable
    _, key = np.unique(np.asarray(keys), return_inverse=True)
    _, group = np.unique(key.reshape(-1).astype(np.int64) * (int(dof.max()) + 1) + dof, return_inverse=True)
    group = group.reshape(-1)
    multi = np.bincount(group)[group] >= 2
    if not multi.any():
        return leader
    rows = np.flatnonzero(multi)
    rows = rows[np.argsort(group[rows], kind="stable")]  # by group, row order within a group
    gid = group[rows]
    t = wrists[rows, :3, 3]
    R = rotation_vectors(wrists[rows])
    d = dof[rows]
    dmax = int(d.max())
    J = np.zeros((len(rows), dmax))  # joints padded with zeros (a group's poses share their DOF count)
    if dmax:
        cols = np.arange(dmax)
        ok = cols[None, :] < d[:, None]
        J[ok] = q[(off[rows][:, None] + cols[None, :])[ok]]
    lead_of = np.empty(int(gid.max()) + 1, np.int64)
    left = np.arange(len(rows))  # positions not yet in a group, by group and row order
    while len(left):
        g = gid[left]
        firsts = left[np.r_[True, g[1:] != g[:-1]]]  # each group's first pose left leads this round
        lead_of[gid[firsts]] = firsts
        L = lead_of[g]
        dt = np.linalg.norm(t[left] - t[L], axis=1)
        ang = np.arccos(np.clip((np.einsum("ij,ij->i", R[left], R[L]) - 1.0) / 2.0, -1.0, 1.0))
        near = np.maximum(dt / params.align_copy_distance, ang / params.align_copy_angle) <= 1.0
        near &= np.all(np.abs(J[left] - J[L]) <= params.align_copy_joint, axis=1)
        near |= left == L  # the leader itself
        leader[rows[left[near]]] = rows[L[near]]
        left = left[~near]
    return leader
