"""Fakes shared by the query tests."""
from __future__ import annotations

import numpy as np
import trimesh

from grasplib.query.align import _edge_feature
from grasplib.query.shape import QueryShape


class LinearHand:
    """Sites move linearly with q (p = p0 + A q, no wrist): enough to test the DLS loop and its stopping rules."""

    def __init__(self, rng, n_sites=6, n_dof=21):
        self.A = rng.normal(scale=0.03, size=(n_sites, 3, n_dof))
        self.p0 = rng.normal(scale=0.05, size=(n_sites, 3))
        self.limits = np.tile([-1.0, 1.0], (n_dof, 1))
        self.n_sites = n_sites

    def sites(self, q, wrist=None):
        p = self.p0 + np.einsum("sjd,...d->...sj", self.A, q)
        return p, np.zeros_like(p)

    def site_jacobian(self, q, wrist=None, sites=None):
        A = self.A if sites is None else self.A[np.asarray(sites)]
        return np.broadcast_to(A, q.shape[:-1] + A.shape).copy()


def sampled_shape(mesh, rng, density=100e4, feat_density=1000e4) -> QueryShape:
    """A QueryShape of ``mesh`` from trimesh's own surface sampling (independent of grasplib.sampling)."""
    n = int(mesh.area * density)
    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 30)))
    nrm = mesh.face_normals[fi]
    pairs = rng.integers(0, n, (int(mesh.area * feat_density), 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    feats = _edge_feature(pts[pairs[:, 0]], nrm[pairs[:, 0]], pts[pairs[:, 1]], nrm[pairs[:, 1]], 0.01)
    return QueryShape(pts, nrm, feats, pairs, mesh=mesh)


def jittered_sphere_contacts(rng, m: int, jitter: float, radius: float = 0.04):
    """``m`` contacts near a sphere of ``radius`` (m): unit outward normals ``(m, 3)`` and points ``(m, 3)`` moved
    off the sphere by Gaussian ``jitter`` (m): random grasps for the wrench and ε tests."""
    nrm = rng.normal(size=(m, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return radius * nrm + rng.normal(scale=jitter, size=(m, 3)), nrm
