"""Starting postures of the authoring tool and the grasp types they author (Feix et al. 2016 GRASP taxonomy).

A :class:`Posture` is a preshape (joint angles, degrees) and closing rates (coupled joint ratios), with how
the hand is placed (slid until it touches, or until its aim point reaches the target) and how the thumb
closes. :data:`POSTURES` holds the built-in ones by name.

Every authored grasp records its type in its labels as ``type:<name>``, ``<name>`` one of
:data:`GRASP_TYPES` (the taxonomy's names in snake case; Feix, Romero, Schmiedmayer, Dollar & Kragic, *The
GRASP taxonomy of human grasp types*, IEEE THMS 46(1), 2016). :data:`GRASP_TYPES` maps each to its number in
the taxonomy, its opposition / power-precision class and the posture that authors it. The power wraps share
one posture (``power_cylinder``): the taxonomy tells them apart by the object's diameter, so
:func:`wrap_type` names a wrap from the diameter.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..hand import FINGERS

__all__ = ["FINGERS", "GRASP_TYPES", "POSTURES", "GraspType", "Posture", "wrap_type"]



@dataclass(frozen=True)
class Posture:
    """A starting posture and how it closes.

    Attributes
    ----------
    name : str
    preshape : {dof name: degrees}; unlisted DOF are 0
    closing : {dof name: relative rate}; a joint moves ``rate * step`` per step (sign = direction); a finger
        with no rate keeps its preshape (a finger curled out of the way in a precision grasp)
    description : str
    thumb : ``"oppose"``: the thumb's CMC pre-rotation is searched so that its pad opposes the fingers
        (:func:`grasplib.author.thumb.close_thumb`); ``"posture"``: it closes along ``closing`` from
        ``preshape``
    thumb_axial : weight against a thumb that pushes along the hand's radial-ulnar axis; 1 for the cylinder
        wrap, whose axis that is, so the thumb wraps around the body rather than pressing on an end
    standoff : m, the palm stops this much farther from the object than ``Params.author_palm_gap`` (a ball
        sits in a cupped hand, which a rigid palm model can only imitate by standing off)
    reach : the hand stops when its aim point reaches the target point, if it has touched nothing before
        (precision grasps: the fingertips go to the object, the palm stays off it); else it slides on until
        its skin touches (power grasps, the target inside the object)
    """

    name: str
    preshape: dict
    closing: dict
    description: str = ""
    thumb: str = "oppose"
    standoff: float = 0.0
    thumb_axial: float = 0.0
    reach: bool = False


def _fingers(mcp: float, pip: float, dip: float, which=FINGERS) -> dict:
    return {f"{f}_{j}": r for f in which for j, r in (("mcp_flex", mcp), ("pip_flex", pip), ("dip_flex", dip))}


def _spread(index: float, middle: float, ring: float, little: float) -> dict:
    # positive = adduction (ulnar for the middle finger); a spread hand abducts index, ring and little
    return {"index_mcp_add": index, "middle_mcp_add": middle, "ring_mcp_add": ring, "little_mcp_add": little}


#: the thumb swings into opposition: palmar abduction and flexion at the CMC, then MCP and IP flexion
_THUMB_OPPOSE = {"thumb_cmc_add": -0.6, "thumb_cmc_flex": 1.0, "thumb_mcp_flex": 0.5, "thumb_ip_flex": 0.6}
#: fingers a precision grasp does not use, curled into the palm out of the object's way (degrees)
_CURLED = (75, 95, 60)
#: the thumb opposed to the finger pads, a 2-5 cm aperture with fingers flexed 30-40 deg (a wider one)
_OPPOSED = {"thumb_cmc_flex": 45, "thumb_cmc_add": -30, "thumb_mcp_flex": 20, "thumb_ip_flex": 30}
_OPPOSED_WIDE = {"thumb_cmc_flex": 30, "thumb_cmc_add": -50, "thumb_mcp_flex": 10, "thumb_ip_flex": 10}

POSTURES: dict[str, Posture] = {
    "power_cylinder": Posture(
        "power_cylinder",
        preshape={**_spread(3, 0, -3, -6), "thumb_cmc_flex": -10, "thumb_cmc_add": -20, "thumb_mcp_flex": 5},
        closing={**_fingers(1.0, 1.0, 0.7), **_THUMB_OPPOSE},
        description="fingers wrap a cylinder side by side; the thumb opposes them around the body",
        thumb_axial=1.0),
    "power_sphere": Posture(
        "power_sphere",
        preshape={**_spread(-12, -2, 8, 14), "thumb_cmc_flex": -10, "thumb_cmc_add": -25, "thumb_mcp_flex": 5},
        closing={**_fingers(1.0, 1.0, 0.7), **_THUMB_OPPOSE},
        description="fingers spread over a ball; the thumb opposes them", standoff=0.01),
    "flat": Posture(
        "flat",
        preshape={**_spread(0, 0, 0, 0), "thumb_cmc_flex": -10, "thumb_cmc_add": -50},
        closing={**_fingers(1.0, 0.25, 0.15), "thumb_cmc_flex": 1.0, "thumb_mcp_flex": 0.6,
                 "thumb_ip_flex": 0.4},
        description="flat fingers under a slab, the thumb pressing on its other face"),
    "lateral": Posture(
        "lateral",
        preshape={**_spread(2, 0, -2, -4), "thumb_cmc_flex": 0, "thumb_cmc_add": -45, "thumb_mcp_flex": 0},
        closing={**_fingers(1.0, 1.0, 0.7), "thumb_cmc_add": 1.0, "thumb_mcp_flex": 0.4, "thumb_ip_flex": 0.3},
        description="fingers wrap a slim object; the thumb lies along its main axis instead of opposing"),
    "cone": Posture(
        "cone",
        preshape={**_spread(-10, -1, 8, 14), "thumb_cmc_flex": -5, "thumb_cmc_add": -40, "thumb_mcp_flex": 10,
                  **{f"{f}_dip_flex": 15 for f in FINGERS}},
        closing={**_fingers(1.0, 0.8, 0.9), "thumb_cmc_flex": 1.0, "thumb_mcp_flex": 0.6, "thumb_ip_flex": 0.7},
        description="fingers converge over a tapering object (a bulb held by its globe)", standoff=0.01),
    # --- precision grasps: the fingertips go to the object (reach), the palm stays off it; the preshape opens
    # an aperture between the finger pads and an opposed thumb, whose centre is the aim point ("pads") ---
    "precision_sphere": Posture(
        "precision_sphere",
        preshape={**_spread(-14, -3, 9, 16), **_fingers(20, 30, 15), **_OPPOSED_WIDE},
        closing={**_fingers(0.8, 1.0, 0.7), **_THUMB_OPPOSE},
        description="fingertips spread round a ball, the thumb opposite, the palm off it", reach=True),
    "precision_disk": Posture(
        "precision_disk",
        preshape={**_spread(-18, -4, 11, 18), **_fingers(15, 30, 15), **_OPPOSED_WIDE},
        closing={**_fingers(1.0, 0.7, 0.5), **_THUMB_OPPOSE},
        description="fingertips round the rim of a disc or lid held from above, the thumb opposite",
        reach=True),
    "tripod": Posture(
        "tripod",
        preshape={**_spread(6, -4, 0, 0), **_fingers(35, 40, 20, ("index", "middle")),
                  **_fingers(*_CURLED, ("ring", "little")), **_OPPOSED},
        closing={**_fingers(0.8, 1.0, 0.7, ("index", "middle")), **_THUMB_OPPOSE},
        description="thumb, index and middle pads on a small object; ring and little curled", reach=True),
    "prismatic_2_finger": Posture(
        "prismatic_2_finger",
        preshape={**_spread(1, 1, 0, 0), **_fingers(30, 30, 15, ("index", "middle")),
                  **_fingers(*_CURLED, ("ring", "little")), **_OPPOSED},
        closing={**_fingers(1.0, 0.6, 0.4, ("index", "middle")), **_THUMB_OPPOSE},
        description="index and middle pads side by side on a slim object, the thumb pad opposite",
        reach=True),
    "palmar_pinch": Posture(
        "palmar_pinch",
        preshape={**_fingers(35, 40, 20, ("index",)), **_fingers(*_CURLED, ("middle", "ring", "little")),
                  **_OPPOSED},
        closing={**_fingers(1.0, 0.8, 0.5, ("index",)), **_THUMB_OPPOSE},
        description="index pad against the thumb pad; the other fingers curled", reach=True),
    "hook": Posture(
        "hook",
        preshape={**_spread(0, 0, 0, 0), **_fingers(10, 10, 5), "thumb_cmc_flex": -10, "thumb_cmc_add": -10},
        closing={**_fingers(0.5, 1.0, 0.8)},
        description="fingers hooked over a bar or handle, the palm against it; the thumb unused", thumb="posture"),
}


@dataclass(frozen=True)
class GraspType:
    """A grasp type of the GRASP taxonomy that the tool authors.

    Attributes
    ----------
    name : the type's name in labels (``type:<name>``), the taxonomy's name in snake case
    feix : its number in Feix et al. 2016 (Fig. 4)
    kind : "power", "intermediate" or "precision" (the taxonomy's columns)
    opposition : "palm", "pad" or "side"
    posture : the :data:`POSTURES` entry that authors it
    """

    name: str
    feix: int
    kind: str
    opposition: str
    posture: str


GRASP_TYPES: dict[str, GraspType] = {t.name: t for t in (
    GraspType("large_diameter", 1, "power", "palm", "power_cylinder"),
    GraspType("small_diameter", 2, "power", "palm", "power_cylinder"),
    GraspType("medium_wrap", 3, "power", "palm", "power_cylinder"),
    GraspType("adducted_thumb", 4, "power", "palm", "lateral"),
    GraspType("light_tool", 5, "power", "palm", "lateral"),
    GraspType("prismatic_2_finger", 8, "precision", "pad", "prismatic_2_finger"),
    GraspType("palmar_pinch", 9, "precision", "pad", "palmar_pinch"),
    GraspType("power_sphere", 11, "power", "palm", "power_sphere"),
    GraspType("precision_disk", 12, "precision", "pad", "precision_disk"),
    GraspType("precision_sphere", 13, "precision", "pad", "precision_sphere"),
    GraspType("tripod", 14, "precision", "pad", "tripod"),
    GraspType("fixed_hook", 15, "power", "palm", "hook"),
    GraspType("parallel_extension", 22, "precision", "pad", "flat"),
    GraspType("sphere_4_finger", 28, "power", "palm", "cone"),
)}


def wrap_type(diameter: float) -> str:
    """The taxonomy's power wrap for a cylinder of this diameter (m): small (< 3 cm), medium, large (> 6 cm)."""
    if diameter < 0.03:
        return "small_diameter"
    return "large_diameter" if diameter > 0.06 else "medium_wrap"
