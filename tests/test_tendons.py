"""Table III as data: shapes, signs (the footnote), units, the Appendix force rule and the A22-A27 decisions."""
from __future__ import annotations

import csv
from importlib import resources

import numpy as np
import pytest

from grasplib.hand import DOF_NAMES, load_hand
from grasplib.tendons import TendonError, load_tendons

FLEXORS = ("FDS", "FDP", "FPL")
EXTENSORS = ("EDC", "ED", "EI", "EDM", "EPL", "EPB")


@pytest.fixture(scope="module")
def tendons():
    return load_hand("default").tendons


@pytest.fixture(scope="module")
def table():
    path = resources.files("grasplib") / "data" / "tendons_table3.csv"
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def arm(t, tendon, dof):
    return t.M[DOF_NAMES.index(dof), t.index(tendon)]


def test_shapes_and_units(tendons, table):
    T = tendons.n_tendons
    assert tendons.M.shape == (21, T) and tendons.P.shape == (T,)
    assert T == len({r["tendon"] for r in table}) - 2  # FDMB and ODM act only on the fixed little CMC
    assert len(set(tendons.names)) == T
    # metres: the largest arm in Table III is adductor pollicis (t) at the CMC, 36.9 mm
    assert np.isclose(np.abs(tendons.M).max(), 36.9e-3)
    assert np.isclose(arm(tendons, "index_FDP", "index_mcp_flex"), 11.1e-3)
    assert np.all(np.any(tendons.M != 0, axis=0))  # every kept tendon moves something
    assert np.all(np.any(tendons.M != 0, axis=1))  # every DOF has a tendon


def test_footnote_signs(tendons):
    for i, name in enumerate(tendons.names):
        kind = name.split("_", 1)[1]
        flex_rows = [j for j, d in enumerate(DOF_NAMES) if d.endswith("_flex") and tendons.M[j, i] != 0]
        if kind in FLEXORS:
            assert flex_rows and np.all(tendons.M[flex_rows, i] > 0), name
        if kind in EXTENSORS:
            assert flex_rows and np.all(tendons.M[flex_rows, i] < 0), name
    # abductors negative on ab/ad rows, adductors positive
    assert arm(tendons, "thumb_APL", "thumb_cmc_add") < 0
    assert arm(tendons, "index_DI1", "index_mcp_add") < 0
    assert arm(tendons, "index_PI1", "index_mcp_add") > 0
    assert arm(tendons, "thumb_AdPt", "thumb_cmc_add") > 0


def test_max_forces_appendix_rule(tendons, table):
    P = dict(zip(tendons.names, tendons.P))
    assert P["index_FDP"] == pytest.approx(143.5)
    assert P["middle_FDS"] == pytest.approx(180.7, abs=0.01)
    np.testing.assert_allclose(tendons.P, 143.5 * tendons.relative_tension / 2.7)
    printed = {r["tendon"]: float(r["max_force_N"]) for r in table}
    for name, p in P.items():
        assert p == pytest.approx(printed[name], abs=0.006), name


def test_register_decisions(tendons, table):
    # A24: middle DI II radial (negative), DI III ulnar (positive, defines the middle finger's sign)
    assert arm(tendons, "middle_DI2", "middle_mcp_add") == pytest.approx(-6.1e-3)
    assert arm(tendons, "middle_DI3", "middle_mcp_add") == pytest.approx(6.1e-3)
    # A25: PIP 2.6, DIP 1.6 for ring PI II and little PI III, like PI I
    for t in ("ring_PI2", "little_PI3", "index_PI1"):
        f = t.split("_")[0]
        assert arm(tendons, t, f"{f}_pip_flex") == pytest.approx(-2.6e-3)
        assert arm(tendons, t, f"{f}_dip_flex") == pytest.approx(-1.6e-3)
    # A23, A26: both adductor pollicis heads RT 3.0; oblique head CMC arms 27 and 17 mm
    P = dict(zip(tendons.names, tendons.P))
    assert P["thumb_AdPt"] == pytest.approx(P["thumb_AdPo"]) == pytest.approx(159.44, abs=0.01)
    assert arm(tendons, "thumb_AdPo", "thumb_cmc_flex") == pytest.approx(27e-3)
    assert arm(tendons, "thumb_AdPo", "thumb_cmc_add") == pytest.approx(17e-3)
    # A22 / A27: opp rows skipped with a reason; tendons with nothing left are listed too
    opp = [s for s in tendons.skipped if s.get("dof") == "opp"]
    assert len(opp) == 3 and all("CMC" in s["reason"] for s in opp)
    assert {"little_FDMB", "little_ODM"} <= {s["tendon"] for s in tendons.skipped}
    assert "little_ADM" in tendons.names  # its MCP/PIP/DIP rows remain
    # every flagged row of the transcription carries a decision
    for r in table:
        if r["issue"]:
            assert r["decision"], (r["tendon"], r["joint"], r["dof"])


def test_thumb_rows_mapped(tendons):
    fpl = tendons.M[:, tendons.index("thumb_FPL")]
    expect = {"thumb_cmc_flex": 14.3, "thumb_cmc_add": -0.2, "thumb_mcp_flex": 13.6, "thumb_mcp_add": 0.1,
              "thumb_ip_flex": 8.7}
    for dof, mm in expect.items():
        assert fpl[DOF_NAMES.index(dof)] == pytest.approx(mm * 1e-3)
    assert np.count_nonzero(fpl) == 5


def test_torques(tendons):
    a = np.zeros(tendons.n_tendons)
    a[tendons.index("index_FDP")] = 1.0
    tau = tendons.torques(a)
    assert tau[DOF_NAMES.index("index_dip_flex")] == pytest.approx(143.5 * 4.1e-3)
    assert np.count_nonzero(tau) == 4
    lo, hi = tendons.max_torques().T
    assert np.all(lo <= 0) and np.all(hi > 0)


def test_bad_table(tmp_path):
    bad = tmp_path / "t.csv"
    bad.write_text("finger,muscle,tendon,relative_tension,joint,dof,moment_arm_mm\n"
                   "index,Flexor Digitorum Profundus,index_FDP,2.7,MCP,flex,-11.1\n")
    with pytest.raises(TendonError, match="sign"):
        load_tendons({"table": str(bad), "reference_force": 143.5, "reference_relative_tension": 2.7}, DOF_NAMES)
    with pytest.raises(TendonError):
        load_tendons({"table": "missing.csv", "reference_force": 1, "reference_relative_tension": 1}, DOF_NAMES)
