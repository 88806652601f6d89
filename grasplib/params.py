"""Every tunable number of grasplib, in SI units, in one place.

The defaults are the paper's (Li, Fu & Pollard 2007) converted once to metres and radians; where the paper is
silent the default is the proposal of ``reference/algorithm.md`` §15 and the field's comment names the
register entry (A1..A30). A :class:`Params` is frozen; derive variants with :meth:`Params.replace`.

Hashes: :meth:`Params.index_hash` covers only the fields that change an index build (sampling, features,
weights), so tuning a query threshold does not make an index stale; :meth:`Params.hash` covers everything and
is stored with every query result.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field

CM = 0.01  # metres per centimetre
CM2 = 1e-4  # square metres per square centimetre
DEG = math.pi / 180.0

#: Fields that an index build depends on. Changing any of them makes a stored index stale.
INDEX_FIELDS = (
    "point_density",
    "feature_density",
    "alpha",
    "eps_fraction",
    "denominator_smoothing",
    "smooth_normals",
    "index_seed",
)


@dataclass(frozen=True)
class Params:
    """All parameters of ingest, index and query (SI units: m, rad, N, kg)."""

    # --- sampling and features (§1-3) ---
    point_density: float = 100 / CM2  #: oriented points per m^2 (paper: 100 per cm^2)
    feature_density: float = 1000 / CM2  #: object pair features per m^2 (paper: 1000 per cm^2)
    alpha: float = 1 * CM  #: m/rad; feature = (d, alpha*theta1, alpha*theta2), so L2 == paper's Dist (Eq. 2)
    smooth_normals: str = "auto"  #: "face", "smooth" or "auto" (A1): interpolate on smooth_shaded meshes
    index_seed: int = 0  #: seed of every random draw in an index build

    # --- weights (§5) ---
    eps_fraction: float = 0.10  #: eps_i = 0.1 * max pairwise Dist among pose i's features (A5)
    denominator_smoothing: float = 1.0  #: added to the matchCount denominator (A6)

    # --- retrieval (§5) ---
    top_poses: int = 5  #: poses passed on to alignment (A8)

    # --- alignment (§6) ---
    eps_edge: float = 0.5 * CM  #: triangle edge-length tolerance
    eps_angle: float = 0.5  #: rad, triangle normal-angle tolerance
    max_alignments_per_pose: int = 2000  #: cap on accepted transforms kept per pose (memory bound)

    # --- pruning (§7) ---
    contact_dist: float = 1.0 * CM  #: every contact within this of the surface
    contact_angle: float = 1.0  #: rad, contact normal vs surface normal
    penetration: float = 1.0 * CM  #: max skin penetration (A11: OCR illegible, 1 cm most likely)

    # --- clustering (§8) ---
    cluster_min_alignments: int = 8  #: poses with this many alignments or fewer are not clustered
    cluster_k: tuple[int, ...] = (2, 3, 4)  #: candidate k for Krzanowski-Lai (A12)
    kmeans_n_init: int = 10

    # --- refinement (§9, A14) ---
    ik_damping: float = 0.1
    ik_max_step: float = 2 * DEG  #: rad per joint per iteration
    ik_max_iter: int = 100
    ik_tol: float = 0.1 * CM  #: stop when all residuals are under 1 mm
    ik_too_far: float = 0.5 * CM  #: contacts farther than this at the start are left alone
    ik_limit_window: float = 20 * DEG  #: joint limits = anatomical ROM  ∩  captured ± this

    # --- quality (§10, A15-A19) ---
    friction: float = 1.0  #: Coulomb mu (A15)
    pyramid_sides: int = 4
    task_tilt: float = 20 * DEG  #: "near vertical" tilt of the four side directions (A16)
    task_up: tuple[float, float, float] = (0.0, 0.0, 1.0)  #: "up" in the object frame (YCB and datasets/: +z)
    gravity: float = 9.81  #: m/s^2
    palm_contacts: str = "exclude"  #: "exclude" or "cap" (A18)
    palm_force_cap: float = 50.0  #: N, normal force cap when palm_contacts == "cap"
    min_quality: float = 0.0  #: candidates with Q <= this are dropped by task-based pruning

    # --- ingest ---
    contact_threshold: float = 0.4 * CM  #: a site within this of the surface (or inside it) is a contact
    ingest_limit_tolerance: float = 10 * DEG  #: captured angles further past a joint limit are refused

    # --- queries ---
    seed: int = 0  #: seed of every random draw in a query

    # --- query implementation (query-only: none of these is in INDEX_FIELDS; see docs/query.md) ---
    max_query_features: int = 6_000_000  #: larger query regions are refused (24 bytes a feature + its tree)
    prefilter_min_poses: int = 2000  #: libraries this large retrieve through the index's exact pre-filter
    align_max_pairs: int = 6000  #: first feature pairs examined per pose in alignment, nearest the edge's first
    align_grid_cell: float = 0.002  #: m, voxel of the fast path's nearest-sample grid for third points
    field_reach: float = 3 * CM  #: approximate signed distance searches this far (deeper counts as far)
    prune_field_tolerance: float = 0.2 * CM  #: field depths this close to the penetration limit: re-measure
    prune_axis_spacing: float = 0.7 * CM  #: spacing of the penetration test's points along capsule axes
    cluster_fit_max: int = 500  #: k-means (and W_k) fit a seeded subsample of this many transforms at most
    kmeans_max_iter: int = 100  #: Lloyd iterations per k-means restart at most
    ik_stall_tol: float = 5e-5  #: m: IK stops when the largest residual improved less than this over ...
    ik_stall_window: int = 5  #: ... this many iterations (a target out of reach; fast path only)

    # --- authoring (grasplib.author: GraspIt-style autograsp; not the paper's algorithm, none in INDEX_FIELDS) ---
    author_step: float = 1.0 * DEG  #: rad, joint step per closing increment (times the posture's rate)
    author_bisections: int = 6  #: halvings of a closing step to locate a first contact
    author_contact_gap: float = 0.0008  #: m, a segment touches when a skin point is this close to an obstacle
    author_palm_gap: float = 0.0015  #: m, the approach stops when the skin is this far from the object
    author_approach_step: float = 0.004  #: m, coarse step of the approach search
    author_penetration_tol: float = 0.001  #: m, skin deeper than this inside the object is backed off
    author_self_clearance: float = 0.002  #: m, skin this close to another segment's capsule at the start is ignored
    author_skin_spacing: float = 0.004  #: m, spacing of the dense hand skin used for collision
    author_sample_density: float = 1.0e6  #: oriented samples per m^2 on the object for the fast distance field
    author_field_bound: float = 0.015  #: m, the fast field's search radius (farther points read +inf)
    author_field_cell: float = 0.0015  #: m, voxel of the fast field's sample lookup (0: a k-d tree, slower)
    author_thumb_grid: int = 9  #: values per thumb CMC DOF in the thumb's pose search
    author_thumb_curl_grid: int = 5  #: values per thumb MCP / IP flexion in that search (x 3 MCP ab/adductions)
    author_thumb_reach: float = 0.015  #: m, a searched thumb pose is curled when a pad site is this near the object
    author_thumb_step: float = 2.0 * DEG  #: rad, curl step of the batched thumb search
    author_thumb_path: int = 12  #: curl steps tried from each searched thumb pose
    author_thumb_paths: int = 400  #: at most this many searched thumb poses are curled
    author_thumb_distinct: float = 10.0 * DEG  #: rad, refined thumb candidates start this far apart in some DOF
    author_thumb_refine: int = 4  #: best distinct search candidates closed again exactly

    # --- query validity and stability ---
    #: "grasp": a built-in task's horizontal axes turn about up with each candidate's hand (Q invariant under
    #: rigid motion); "object": the object's x and y, as before issue 11
    task_frame: str = "grasp"
    #: "geometry": the query's samples are drawn from params.index_seed on the canonically ordered mesh, a
    #: function of the geometry alone (any seed, any file, any pose: the same samples); "random": from the seed
    query_sampling: str = "geometry"
    cluster_method: str = "fit"  #: "fit" (best contact fit first, stable) or "kmeans" (the paper's k-means + KL)
    cluster_distance: float = 2 * CM  #: m, "fit": alignments whose wrists are this close (and ...
    cluster_angle: float = 20 * DEG  #: rad, ... this close in rotation) as the leader join its cluster
    cluster_max_per_pose: int = 4  #: "fit": clusters (candidates) per pose at most (the paper's k <= 4)
    refine_penetration: float = 0.1 * CM  #: m, settling keeps the capsule skin at most this deep in the object
    refine_axis_spacing: float = 0.2 * CM  #: m, settling measures the capsules along their axes this often
    refine_clearance: float = 0.05 * CM  #: m, added to a wrist correction beyond the depth it resolves
    refine_wrist_max: float = 2 * CM  #: m, total wrist translation settling may apply
    refine_sweep: float = 40 * DEG  #: rad, a finger's flexion sweep reaches ± this from the IK angles
    refine_sweep_step: float = 3 * DEG  #: rad, grid step of the finger sweep
    refine_bisect: int = 4  #: bisections of the sweep step where a finger crosses the penetration limit
    refine_rounds: int = 3  #: rounds of wrist correction + finger sweep at most
    refine_settle: bool = True  #: run the settling after the contact IK (False: the paper's IK only)
    refine_thumb_steps: int = 9  #: thumb CMC ab/adduction offsets tried where the thumb does not oppose (<2: off)
    refine_thumb_abduction: float = 40 * DEG  #: rad, those offsets span ± this
    refine_thumb_margin: float = 10 * DEG  #: rad, the thumb is turned when it opposes less than the check's angle + this
    retrieve_min_valid: int = 1  #: retrieval goes on in batches of top_poses until this many candidates pass ...
    retrieve_max_poses: int = 20  #: ... (every check, Q > min_quality) or this many poses were aligned
    retrieve_per_object: int = 2  #: poses of one source object per retrieval batch at most (diversity)
    quality_policy: str = "rank"  #: Q <= min_quality: "rank" (kept, after the others, by epsilon) or "drop"
    quality_cap: float = 1000.0  #: Q_rank of an LP unbounded along every task direction (Q = inf), and the cap
    dedup_distance: float = 1 * CM  #: m, a candidate whose wrist is this close (and ...
    dedup_angle: float = 10 * DEG  #: rad, ... this close in rotation) to a better one's is a duplicate

    # --- evaluation (validity) --- (grasplib.evaluate; query-only, none in INDEX_FIELDS; docs/evaluate.md)
    valid_penetration: float = 0.2 * CM  #: m, a valid grasp's whole-skin penetration is at most this
    valid_min_contacts: int = 3  #: a valid grasp touches the object with at least this many hand segments
    valid_min_patches: int = 3  #: ... in at least this many distinct contact patches (one on the thumb)
    eval_friction: float = 1.0  #: Coulomb mu of the Ferrari-Canny epsilon (and the validity force closure)
    eval_cone_edges: int = 8  #: edges of the pyramid inscribed in each friction cone (epsilon)
    eval_skin_spacing: float = 0.2 * CM  #: m, spacing of the capsule-axis points of the hand-in-object depth
    eval_surface_spacing: float = 0.2 * CM  #: m, covering radius of the object-surface grid points
    eval_patch_link: float = 0.4 * CM  #: m, contact points this close on the same/adjacent segment: one patch
    eval_patch_cell: float = 0.15 * CM  #: m, contact points are binned per segment in hand-frame cubes this big
    eval_patch_points: int = 2  #: contact points kept per patch for epsilon (deepest, then farthest-point)
    eval_max_contacts: int = 12  #: contact points for epsilon at most (patches take turns, largest first)
    eval_thumb_opposition: float = 100 * DEG  #: rad, a non-thumb patch pushes at least this far from the thumb
    eval_force_closure_eps: float = 1e-9  #: force closure when the LP margin (a contact weight, <= 1/n) exceeds this
    eval_voxel_pitch: float = 0.1 * CM  #: m, voxel edge of the solid hand-object intersection volume
    eval_sim_steps: int = 1000  #: MuJoCo steps per gravity direction of the hold test
    eval_sim_timestep: float = 0.002  #: s, MuJoCo time step (1000 steps = 2 s)
    eval_sim_timeconst: float = 0.005  #: s, contact solref time constant (stiff: >= 2 time steps)
    eval_sim_squeeze: float = 0.1 * CM  #: m, touching capsules are pushed this far into the object (the grip)
    eval_sim_torsion: float = 0.005  #: m, torsional friction of a contact (soft fingertip)
    eval_sim_impratio: float = 1.0  #: MuJoCo impratio (ratio of frictional to normal constraint impedance)
    eval_sim_noslip: int = 10  #: MuJoCo noslip iterations: no soft-friction creep where friction suffices
    eval_sim_max_translation: float = 2 * CM  #: m, the object moved less than this: held
    eval_sim_max_rotation: float = 20 * DEG  #: rad, ... and turned less than this
    eval_sim_hulls: int = 16  #: convex pieces of the object's V-HACD decomposition at most (first try)
    eval_sim_max_hulls: int = 128  #: ... doubled (with the resolution) up to this while the pieces swallow the hand
    eval_sim_resolution: int = 50_000  #: V-HACD voxel resolution (first try; doubled with the hulls)

    extra: dict = field(default_factory=dict, compare=False, hash=False)  #: free-form, not hashed

    def replace(self, **changes) -> "Params":
        """A copy with some fields changed (unknown names raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("extra")
        d["cluster_k"] = list(d["cluster_k"])
        d["task_up"] = list(d["task_up"])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Params":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise TypeError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        d = dict(d)
        for name in ("cluster_k", "task_up"):
            if name in d:
                d[name] = tuple(d[name])
        return cls(**d)

    def hash(self) -> str:
        """Hash of every field (stored with query results)."""
        return _digest(self.to_dict())

    def index_hash(self) -> str:
        """Hash of the fields an index build depends on (:data:`INDEX_FIELDS`)."""
        d = self.to_dict()
        return _digest({k: d[k] for k in INDEX_FIELDS})


def _digest(d: dict) -> str:
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=float).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


DEFAULT = Params()
