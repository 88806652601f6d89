"""Fakes shared by the query tests."""
from __future__ import annotations

import numpy as np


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
