"""The rank stage computes Ferrari-Canny epsilon lazily (upper bounds, best first): the order it takes and
the epsilon of every candidate it takes are exactly those of the full sort."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from grasplib.evaluate.wrench import ferrari_canny
from grasplib.query import pipeline as PL
from tests.query_fakes import jittered_sphere_contacts


def _cands(rng, n):
    out = []
    for i in range(n):
        pts, nrm = jittered_sphere_contacts(rng, int(rng.integers(3, 9)), 0.003)
        fc = bool(rng.random() > 0.15)
        ch = SimpleNamespace(force_closure=fc, wrench_frame=(np.zeros(3), 0.05, 0.5, 8), contact_points=pts,
                             contact_normals=nrm)
        out.append(SimpleNamespace(check={"epsilon": None if fc else 0.0}, _grasp_check=ch,
                                   retrieval_rank=int(rng.integers(0, n // 2)), underhand=bool(rng.random() < 0.3),
                                   name=i))
    # a few exact copies (the same grasp retrieved twice): ties broken by position, as a stable sort does
    for j in range(0, n, 7):
        c = out[j]
        out.append(SimpleNamespace(check=dict(c.check), _grasp_check=c._grasp_check,
                                   retrieval_rank=c.retrieval_rank, underhand=c.underhand, name=len(out)))
    return out


def _exact(c):
    ch = c._grasp_check
    if not ch.force_closure:
        return 0.0
    com, scale, mu, edges = ch.wrench_frame
    return ferrari_canny(ch.contact_points, ch.contact_normals, com, mu, edges, scale)


@pytest.mark.parametrize("seed,top", [(0, 3), (1, 5), (2, 1), (3, 100)])
def test_lazy_epsilon_order_is_the_full_sort(seed, top):
    rng = np.random.default_rng(seed)
    low = _cands(rng, 40)
    side = seed % 2 == 0

    def tier(c):
        return int(side and c.underhand)

    want = sorted(low, key=lambda c: (tier(c), -_exact(c), c.retrieval_rank))[:top]
    kept = []
    taken, rest = PL._by_epsilon(list(low), tier, lambda: len(kept) >= top, kept.append)
    assert [c.name for c in taken] == [c.name for c in want]
    assert len(taken) + len(rest) == len(low)
    for c in taken:
        assert c.check["epsilon"] == _exact(c)  # bitwise: the same wrenches and hull
    if top < len(low):
        computed = sum(c.check["epsilon"] is not None for c in low if c._grasp_check.force_closure)
        assert computed < sum(c._grasp_check.force_closure for c in low)  # some hulls were skipped


@pytest.mark.parametrize("seed,top", [(4, 3), (5, 8)])
def test_hulls_ahead_in_a_thread_change_nothing(seed, top):
    """With the helper thread (_Hulls: the runner-up's hull started while one is computed) the order, the
    candidates that get an epsilon and every value are those of computing each hull when asked."""
    rng = np.random.default_rng(seed)
    low = _cands(rng, 30)
    twin = [SimpleNamespace(check=dict(c.check), _grasp_check=c._grasp_check, retrieval_rank=c.retrieval_rank,
                            underhand=c.underhand, name=c.name) for c in low]

    def tier(c):
        return int(c.underhand)

    runs = []
    for cands, hulls in ((low, None), (twin, PL._Hulls())):
        kept = []
        taken, rest = PL._by_epsilon(list(cands), tier, lambda kept=kept: len(kept) >= top, kept.append, hulls)
        if hulls is not None:
            assert hulls._futures  # some runner-up was started ahead and never asked for
            hulls.close()
        runs.append(([c.name for c in taken], [c.name for c in rest], [c.check["epsilon"] for c in cands]))
    assert runs[0] == runs[1]
    assert any(e is None for e in runs[0][2])  # some hulls are still not needed at all


@pytest.mark.parametrize("seed,top", [(6, 3), (7, 6)])
def test_ray_shooting_bounds_skip_hulls_and_change_no_order(seed, top, monkeypatch):
    """The ray-shooting LPs only tighten bounds: the order taken and every ε are those without them, with
    fewer hulls computed."""
    rng = np.random.default_rng(seed)
    low = _cands(rng, 40)
    side = seed % 2 == 1

    def tier(c):
        return int(side and c.underhand)

    runs = []
    for steps in (0, PL._EPS_RAY_STEPS):
        monkeypatch.setattr(PL, "_EPS_RAY_STEPS", steps)
        cands = [SimpleNamespace(check=dict(c.check), _grasp_check=c._grasp_check, retrieval_rank=c.retrieval_rank,
                                 underhand=c.underhand, name=c.name) for c in low]
        kept = []
        taken, rest = PL._by_epsilon(cands, tier, lambda kept=kept: len(kept) >= top, kept.append)
        computed = sum(c.check["epsilon"] is not None for c in cands if c._grasp_check.force_closure)
        runs.append(([c.name for c in taken], [c.name for c in rest], [c.check["epsilon"] for c in taken], computed))
    assert PL._EPS_RAY_STEPS > 0
    assert runs[0][:3] == runs[1][:3]
    assert runs[1][3] < runs[0][3]


@pytest.mark.parametrize("seed,top", [(8, 4), (10, 6), (11, 3)])
def test_twins_of_kept_candidates_skip_their_hulls_and_change_no_kept_one(seed, top):
    """A candidate that is the same grasp as one already kept is dropped whatever its ε: with ``has_twin`` it
    goes to the rest without a hull; the kept candidates, their order and their ε are unchanged."""
    rng = np.random.default_rng(seed)
    low = _cands(rng, 40)
    group = {c.name: int(rng.integers(0, 8)) for c in low}  # same group = the same grasp (near wrists)

    def tier(c):
        return 0

    runs = []
    for use in (False, True):
        cands = [SimpleNamespace(check=dict(c.check), _grasp_check=c._grasp_check, retrieval_rank=c.retrieval_rank,
                                 underhand=c.underhand, name=c.name) for c in low]
        kept, dups = [], []

        def keep(c, kept=kept, dups=dups):
            (dups if any(group[k.name] == group[c.name] for k in kept) else kept).append(c)

        def has_twin(c, kept=kept):
            return any(group[k.name] == group[c.name] for k in kept)

        taken, rest = PL._by_epsilon(cands, tier, lambda kept=kept: len(kept) >= top, keep, None,
                                     has_twin if use else None)
        assert len(taken) + len(rest) == len(cands)
        computed = sum(c.check["epsilon"] is not None for c in cands if c._grasp_check.force_closure)
        runs.append(([c.name for c in kept], [c.check["epsilon"] for c in kept], len(dups), computed))
    assert runs[0][:2] == runs[1][:2]
    assert runs[0][2] > 0  # some candidates taken were duplicates without has_twin
    assert runs[1][3] < runs[0][3]
