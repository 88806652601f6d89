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


@pytest.mark.parametrize("seed", range(6))
def test_two_level_bounds_cluster_as_the_full_fits(seed):
    """``tighten`` (a bound between ``lower`` and the fit): the same clusters; each alignment tightened at most
    once and measured exactly only once tightened."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 600))
    W = _wrists(rng, n, 0.6)
    fit = rng.uniform(0, 0.004, n)
    if seed % 2:
        fit[rng.integers(0, n, n // 3)] = fit[0]
    mid = fit - rng.uniform(0, 0.0005, n) * (seed % 3 != 2)
    lower = mid - rng.uniform(0, 0.002, n)
    lower[rng.random(n) < 0.2] = 0.0
    tightened, measured = [], []

    def tighten(idx):
        tightened.extend(int(i) for i in idx)
        return mid[idx]

    def exact(idx):
        assert set(int(i) for i in idx) <= set(tightened)
        measured.extend(int(i) for i in idx)
        return fit[idx]

    full = cluster_by_fit(W, fit, DEFAULT)
    lazy = cluster_by_fit(W, None, DEFAULT, lower=lower, exact=exact, tighten=tighten)
    assert np.array_equal(full.labels, lazy.labels)
    assert np.array_equal(full.representatives, lazy.representatives)
    assert np.array_equal(full.sizes, lazy.sizes)
    assert len(set(tightened)) == len(tightened) and len(set(measured)) == len(measured)
    if n > 200:
        assert len(measured) < len(tightened) < n  # each level spared some


def test_lazy_fit_levels_are_the_full_computation(rng):
    """The pipeline's lazy fit: ``lower`` <= ``tighten`` <= ``exact`` and the two last bit for bit the eager
    values (contact_fit + the deepest axis point by the field over every alignment at once), whatever the
    subsets and order they are asked in."""
    import trimesh

    from grasplib.geometry import random_rigid
    from grasplib.hand import load_hand
    from grasplib.params import Params
    from grasplib.query.pipeline import FieldDistances, _deepest, _fit_parts, _LazyFit, contact_fit
    from grasplib.query.prune import apply, capsule_samples
    from grasplib.query.refine import skin_signed_distance
    from tests.query_fakes import sampled_shape

    mesh = trimesh.creation.capsule(height=0.12, radius=0.035, count=[24, 24])
    shape = sampled_shape(mesh, rng, 100e4, 300e4)
    P = Params()
    hand = load_hand("default")
    a, b, r = hand.capsules(hand.zero_pose)
    axis, radius = capsule_samples(a, b, r, P.prune_axis_spacing)
    axis = axis - [*axis.mean(0)[:2], np.min(axis[:, 2] - radius) - 0.09]  # the hand at the object's top
    contacts = shape.points[rng.choice(shape.n_points, 4, replace=False)]
    normals = shape.normals[[np.argmin(np.linalg.norm(shape.points - c, axis=1)) for c in contacts]]
    T = random_rigid(rng, 300, scale=0.01)
    eager = contact_fit(T, contacts, normals, shape, P)
    deepest = _deepest(skin_signed_distance(shape, apply(T, axis), radius, exact=False), radius, P.fit_depth_floor)
    eager = eager + deepest
    assert (deepest > 0).any() and (deepest == 0).any()  # both kinds of alignment
    lazy = _LazyFit(shape, *_fit_parts(T, contacts, normals, shape, P), FieldDistances(shape, apply(T, axis), radius),
                    radius, P.fit_depth_floor)
    order = rng.permutation(len(T))
    parts = np.array_split(order, 7)
    tight = np.full(len(T), np.nan)
    for p in parts[:4]:
        tight[p] = lazy.tighten(p)
    got = np.full(len(T), np.nan)
    for p in parts[::-1]:
        got[p] = lazy.exact(p)
    for p in parts[4:]:
        tight[p] = lazy.tighten(p)
    np.testing.assert_array_equal(got, eager)
    np.testing.assert_array_equal(tight, np.sqrt(lazy.ang2.mean(axis=1)) + deepest)
    assert np.all(lazy.lower <= tight) and np.all(tight <= got)
    assert (lazy.lower < tight).any()  # the field's depths tighten some
