"""k-means: the one implementation (query clustering, index descriptor bins).

Lloyd iterations from k-means++ or random seeding, all restarts batched in numpy (one ``(R, n, k)``
distance array a step): ~1 ms for the few hundred 9-D rotation vectors a query clusters, a few ms for the
16k 3-D pose features an index bins. Randomness comes only from the caller's ``numpy.random.Generator``.
"""
from __future__ import annotations

import numpy as np

__all__ = ["kmeans", "INITS"]

#: seeding rules: "k-means++" (D² sampling, Arthur & Vassilvitskii 2007) or "random" (k distinct points)
INITS = ("k-means++", "random")


def kmeans(X: np.ndarray, k: int, n_init: int, rng: np.random.Generator, max_iter: int = 100,
           init: str = "k-means++") -> tuple[np.ndarray, np.ndarray, float]:
    """k-means of ``X`` into ``k`` clusters, best of ``n_init`` restarts (smallest inertia).

    Parameters
    ----------
    X : (n, p) float64
        The points (any units; the distance is Euclidean).
    k : int
        Number of clusters, ``1 <= k <= n``.
    n_init : int
        Restarts (run at once); values below 1 count as 1.
    rng : numpy.random.Generator
        The only source of randomness (the seeding).
    max_iter : int
        Lloyd iterations per restart at most (they stop earlier when no label changes).
    init : {"k-means++", "random"}
        Seeding: D² sampling, or ``k`` distinct points drawn uniformly.

    Returns
    -------
    labels : (n,) int64
        Cluster of each point.
    centres : (k, p) float64
        Cluster means (a cluster left empty takes the point farthest from its centre).
    inertia : float
        Within-cluster sum of squared distances, in ``X``'s units squared.
    """
    X = np.asarray(X, np.float64)
    n, p = X.shape
    R = max(1, int(n_init))
    if not 1 <= k <= n:
        raise ValueError(f"k-means needs 1 <= k <= n, got k={k}, n={n}")
    if init not in INITS:
        raise ValueError(f"unknown k-means init {init!r} (expected one of {INITS})")
    x2 = np.einsum("ij,ij->i", X, X)

    def sqdist(C):  # (R, k, p) -> (R, n, k) squared distances
        c2 = np.einsum("rkj,rkj->rk", C, C)
        return np.maximum(x2[None, :, None] - 2.0 * (X @ np.swapaxes(C, 1, 2)) + c2[:, None, :], 0.0)

    C = np.empty((R, k, p))
    if init == "random":
        for r in range(R):
            C[r] = X[rng.choice(n, k, replace=False)]
    else:
        # k-means++: each next centre drawn with probability proportional to the squared distance to the
        # nearest centre so far (every restart at once)
        first = rng.integers(n, size=R)
        C[:, 0] = X[first]
        d2 = np.maximum(x2[None] - 2.0 * (C[:, 0] @ X.T) + x2[first][:, None], 0.0)  # (R, n)
        for j in range(1, k):
            tot = d2.sum(axis=1)
            u = rng.random(R) * tot
            pick = np.minimum((np.cumsum(d2, axis=1) <= u[:, None]).sum(axis=1), n - 1)
            C[:, j] = X[pick]
            d2 = np.minimum(d2, np.maximum(x2[None] - 2.0 * (C[:, j] @ X.T) + x2[pick][:, None], 0.0))
    rows = np.arange(R)[:, None]
    labels = np.full((R, n), -1, np.int64)
    for _ in range(int(max_iter)):
        D = sqdist(C)
        new = np.argmin(D, axis=2)
        if np.array_equal(new, labels):
            break
        labels = new
        # centres = means of members (an emptied cluster takes the point farthest from its centre)
        slot = (rows * k + labels).ravel()  # (R n,) cluster of each point in each restart
        counts = np.bincount(slot, minlength=R * k).reshape(R, k).astype(np.float64)
        sums = np.stack([np.bincount(slot, weights=np.tile(X[:, c], R), minlength=R * k) for c in range(p)],
                        axis=1).reshape(R, k, p)
        empty = counts == 0
        C = np.where(empty[..., None], C, sums / np.maximum(counts, 1.0)[..., None])
        if empty.any():
            far = np.argmax(np.take_along_axis(D, labels[..., None], 2)[..., 0], axis=1)
            for r, j in zip(*np.nonzero(empty)):
                C[r, j] = X[far[r]]
    D = sqdist(C)
    labels = np.argmin(D, axis=2)
    inertia = np.take_along_axis(D, labels[..., None], 2)[..., 0].sum(axis=1)
    best = int(np.argmin(inertia))
    return labels[best], C[best], float(inertia[best])
