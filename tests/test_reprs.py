"""Short reprs (issue 15): printing a result says what it is in one line, not kilobytes of arrays."""
from __future__ import annotations

import dataclasses

import numpy as np

from grasplib.query.results import Candidate, PoseReport, QueryResult


def _candidate(rank=1, Q=1.76, name="softball", **kw) -> Candidate:
    values = {}
    for f in dataclasses.fields(Candidate):
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
            continue
        values[f.name] = {"int": 0, "float": 0.0, "str": "", "list": [], "dict": {}}.get(
            str(f.type), np.zeros((400, 3)))  # arrays: big enough to make a dataclass repr kilobytes long
    values.update(rank=rank, Q=Q, object_name=name, grasp_id="00cf1171c9d233d1", max_penetration=0.0012,
                  contact_sites=["thumb_distal_2", "index_distal_2", "middle_distal_2"])
    values.update(kw)
    return Candidate(**values)


def test_query_result_repr_is_one_short_line():
    res = QueryResult(candidates=[_candidate(), _candidate(2, 1.2, "mug")], dropped=[_candidate(0, 0.0)] * 8,
                      poses=[], meta={"mesh": "/data/ycb/spray.obj"})
    assert repr(res) == "QueryResult(spray.obj: 2 candidates, best Q 1.76 softball, 8 dropped)"
    assert repr(res.candidates[0]) == ("Candidate(#1 softball 00cf1171, Q 1.76, penetration 1.2 mm, "
                                       "3 contacts)")
    gone = _candidate(0, 0.0, dropped="thumb does not oppose", dropped_at="check")
    assert "dropped at check: thumb does not oppose" in repr(gone)
    assert len(repr(res.candidates)) < 200 and "\n" not in repr(res)
    empty = QueryResult(candidates=[], dropped=[], poses=[], meta={"mesh": "x.obj"}, reason="region too small")
    assert repr(empty) == "QueryResult(x.obj: no candidates, 0 dropped: region too small)"


def test_pose_report_and_unbounded():
    p = PoseReport("ab" * 8, "o", "mug", "whole", 3, 0.01, 0.0123, True, survivors=12, candidates=2)
    assert repr(p) == "PoseReport(#3 mug abababab, E^w 1.23 cm, 12 alignments kept, 2 candidates)"
    c = _candidate(Q=float("inf"), Q_unbounded=True)
    assert "Q unbounded" in repr(c)
