"""The lazy clustering fits (grasplib.query.cluster.cluster_by_fit with ``lower``/``exact``): the same
clusters as the fits given in full, measuring fewer alignments."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grasplib.params import DEFAULT
from grasplib.query.cluster import cluster_by_fit


def _wrists(rng, n, spread):
    W = np.tile(np.eye(4), (n, 1, 1))
    W[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=spread, size=(n, 3))).as_matrix()
    W[:, :3, 3] = rng.normal(scale=0.03, size=(n, 3))
    return W


@pytest.mark.parametrize("seed", range(6))
def test_lazy_fit_clusters_as_the_full_fits(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    W = _wrists(rng, n, 0.6)
    fit = rng.uniform(0, 0.004, n)
    if seed % 2:  # exact ties (mirror placements): the earlier alignment must lead
        fit[rng.integers(0, n, n // 3)] = fit[0]
    lower = fit - rng.uniform(0, 0.001, n) * (seed % 3 != 2)  # seed 2, 5: exact bounds
    lower[rng.random(n) < 0.2] = 0.0
    measured = []

    def exact(idx):
        measured.extend(int(i) for i in idx)
        return fit[idx]

    full = cluster_by_fit(W, fit, DEFAULT)
    lazy = cluster_by_fit(W, None, DEFAULT, lower=lower, exact=exact)
    assert np.array_equal(full.labels, lazy.labels)
    assert np.array_equal(full.representatives, lazy.representatives)
    assert np.array_equal(full.sizes, lazy.sizes)
    assert full.k == lazy.k
    assert len(set(measured)) == len(measured)  # each alignment measured once
    if n > 100:
        assert len(measured) < n  # the bounds spared some


def test_lazy_fit_needs_the_bound_to_hold():
    """A 'bound' above a fit can lose its leader: the laziness relies on lower <= fit (tested above)."""
    rng = np.random.default_rng(0)
    W = _wrists(rng, 50, 1.0)
    fit = np.linspace(0.001, 0.002, 50)
    lower = fit.copy()
    lower[10] = 1.0  # wrong: the best alignment hidden behind a bound above the others
    fit[10] = 0.0
    lazy = cluster_by_fit(W, None, DEFAULT, lower=lower, exact=lambda idx: fit[idx])
    full = cluster_by_fit(W, fit, DEFAULT)
    assert full.representatives[0] == 10 and lazy.representatives[0] != 10
