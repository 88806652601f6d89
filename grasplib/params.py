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
import numbers
from dataclasses import dataclass, field

from .units import CM, CM2, DEG

#: Fields that an index build depends on. Changing any of them makes a stored index stale.
INDEX_FIELDS = (
    "point_density",
    "feature_density",
    "alpha",
    "eps_fraction",
    "denominator_smoothing",
    "smooth_normals",
    "index_seed",
    "index_den_sample",
    "prefilter_bins",
    "prefilter_cell",
    "prefilter_train_per_bin",
    "prefilter_min_per_bin",
)

#: Fields that decide what ingest stores in a record (contacts, limits). Changing one does not touch stored
#: records: re-ingest the captures to apply it.
INGEST_FIELDS = (
    "contact_threshold",
    "ingest_limit_tolerance",
    "mapping_residual_warning",
    "marker_object_far",
)

#: Fields no result depends on (threads, batch sizes, switch-over points): a change only makes work faster or
#: slower.
SPEED_FIELDS = (
    "workers",
    "prune_bounds_stride",
    "query_threads_above",
    "refine_threads_above",
    "field_sort_above",
    "field_sort_cell",
    "library_max_segments",
)

#: Module-level numbers of grasplib, ingest and index that are deliberately *not* Params fields, and why.
#: Params holds every number that changes a result or trades speed, memory or accuracy in a way a user may tune;
#: these are units, mathematics and round-off, formats and conventions (versions, codes, record rules), data
#: (posture tables, generator shapes, versioned), presentation, and internal block sizes and switch-over points
#: that change no result. tests/test_constants.py scans the packages and fails on a module-level number that
#: is neither here nor in :data:`PENDING`; docs/architecture.md lists both (docs/make_params_table.py).
CONSTANTS = {
    # units and mathematics
    "grasplib.units.MM": "unit: metres per millimetre",
    "grasplib.units.CM": "unit: metres per centimetre",
    "grasplib.units.CM2": "unit: square metres per square centimetre",
    "grasplib.units.DEG": "unit: radians per degree",
    "grasplib.units.LENGTH_UNITS": "unit table: metres per length unit",
    "grasplib.units.ANGLE_UNITS": "unit table: radians per angle unit",
    "grasplib.tasks._FORCE_UNITS": "unit table of task files (newtons; weight = mass x gravity)",
    "grasplib.tasks._TORQUE_UNITS": "unit table of task files (newton metres)",
    "grasplib.query.align._PERMS": "mathematics: the 6 permutations of a triangle's corners",
    "grasplib.query.align._COS_SLACK": "round-off: slack on cosines of unit normals (1e-6, far below eps_angle)",
    "grasplib.query.shape._QUANTA": "internal: 16-bit quantised sort key of the alignment's feature box index "
                                    "(a radix sort); changes no result",
    "grasplib.query.shape._F64_BLOCK": "internal: rows of the feature box index whose float64 features are "
                                       "computed together; changes no result (elementwise)",
    "grasplib.cli._startup.SCIPY_CHECKED": "compatibility: the SciPy versions whose docstring rewriting the CLI's "
                                           "start-up skips (checked in their source); changes no result",
    "grasplib.mesh.MERGE_TOLERANCE": "round-off: 1e-8 m, far below scan resolution and far above float error at "
                                     "0.1 m; merges coincident vertices (texture seams), changes no geometry",
    "ingest.markers.calibration.EPS": "mathematics: step of auxiliary points of a function linear in it (any "
                                      "non-zero step gives the same result to round-off)",
    "ingest.markers.fit.N_POSE": "mathematics: the 6 DOF of a rigid wrist pose",
    "grasplib.hands.mjcf_export.DENSITY": "nature: soft tissue, ~water (kg/m^3), for exported bodies' masses; "
                                          "grasplib itself uses no masses of the hand",
    "grasplib.record_contacts.MIN_CONTACTS": "algorithm: the alignment triangle needs 3 contacts (the validity rule "
                                    "is Params.valid_min_contacts)",
    # formats and conventions
    "grasplib.errors.EXIT_OK": "format: exit code", "grasplib.errors.EXIT_CHECK_FAILED": "format: exit code",
    "grasplib.errors.EXIT_USAGE": "format: exit code", "grasplib.errors.EXIT_LOCKED": "format: exit code",
    "grasplib.errors.EXIT_STALE": "format: exit code", "grasplib.errors.EXIT_DATA": "format: exit code",
    "grasplib.errors.EXIT_SYSTEM": "format: exit code", "grasplib.errors.EXIT_INTERNAL": "format: exit code",
    "grasplib.library.schema.SCHEMA_VERSION": "format: library schema version",
    "grasplib.library.schema.TABLES": "format: the library's column table (shapes, dtypes)",
    "grasplib.indexdata.INDEX_FORMAT": "format: stored index version",
    "grasplib.evaluate.physics.DECOMP_VERSION": "format: version of the cached convex decompositions",
    "grasplib.export.acronym.VERSION": "format: export version", "grasplib.export.query_table.VERSION":
    "format: export version", "grasplib.export.table.VERSION": "format: export version",
    "grasplib.hand.VERSION": "format: hand definition version",
    "grasplib.capture_json.FORMAT_VERSION": "format: capture JSON version",
    "ingest.joints.FORMAT_VERSION": "format: joint-position capture version",
    "ingest.bvh._AXIS": "format: BVH channel axis letters",
    "grasplib.record_contacts._DEGENERATE_RATIO": "format: the record rule of grasplib.records.triangle_is_degenerate "
                                         "(stored records were validated against it)",
    "grasplib.tendons._SIGN": "convention: moment-arm signs of the paper's Table III footnote",
    "grasplib.matching.WORKERS": "convention: scipy's -1 (every core) when a caller passes no Params.workers",
    "grasplib.cli.VERBOSE_FLAGS": "format: -v levels of the command line",
    "grasplib.cli._args.MAX_SEED": "format: seeds are stored as int64",
    "grasplib.cli._args.MAX_DIGITS": "format: a command-line number longer than this is a mistake, not a value",
    # data (versioned definitions)
    "grasplib.author.postures._THUMB_OPPOSE": "data: posture definition (degrees / rates)",
    "grasplib.author.postures._CURLED": "data: posture definition (degrees)",
    "grasplib.author.postures._OPPOSED": "data: posture definition (degrees)",
    "grasplib.author.postures._OPPOSED_WIDE": "data: posture definition (degrees)",
    "grasplib.author.thumb.THUMB_CURL": "data: the thumb's curl synergy (relative MCP / IP rates)",
    "grasplib.author.postures.POSTURES": "data: the authoring postures (degrees, closing rates)",
    "grasplib.author.postures.GRASP_TYPES": "data: the GRASP-taxonomy types (postures and approaches)",
    "grasplib.author.families.FAMILIES": "data: the generated object families' shapes and ranges, versioned by "
                                         "GENERATOR_VERSION",
    "ingest.joints.OPENPOSE21": "format: the OpenPose-21 joint layout",
    "grasplib.library.schema.MIGRATIONS": "format: schema migrations by version",
    "grasplib.author.families.UP": "data: the generated objects' up (+z, as datasets/)",
    "grasplib.author.families.PAD_DEPTH": "data: generator shape, versioned by GENERATOR_VERSION",
    "grasplib.author.families.EDGE_DROP": "data: generator shape, versioned by GENERATOR_VERSION",
    # presentation
    "grasplib.render.VIEWS": "presentation: camera elevation / azimuth of the named views",
    "grasplib.render.HAND_RGBA": "presentation: colour", "grasplib.render.OBJECT_RGBA": "presentation: colour",
    "grasplib.render.SITE_RGB": "presentation: colour", "grasplib.render.CONTACT_RGB": "presentation: colour",
    # internal block sizes and switch-over points (no result depends on them)
    "grasplib.counting.LEAFSIZE": "internal: counting-tree leaf size (counts are exact whatever it is)",
    "grasplib.counting._STACK": "internal: traversal stack, bounded by the tree's depth",
    "grasplib.counting._BATCH": "internal: queries sharing one tree traversal (counts are exact whatever it is)",
    "grasplib.counting._MORTON_BITS": "internal: resolution of the Morton order of the queries (any order is exact)",
    "grasplib.counting._CHUNK": "internal: query batches per parallel work item",
    "grasplib.counting._SCAN_PAIRS": "internal: switch-over from a scan to a tree",
    "grasplib.matching.FEATURE_LEAFSIZE": "internal: k-d tree leaf size (results are exact whatever it is)",
    "grasplib.query.retrieval.SCREEN_ROUNDS": "internal: in which rounds the pre-filter searches a screened "
                                              "pose's features; speed only, results exact whatever they are",
    "grasplib.query.retrieval.PRESCREEN": "internal: how much of the library the pre-filter screens by its "
                                          "descriptors before its cells; speed only, results exact whatever it is",
    "grasplib.query.retrieval.BOUND_BLOCK": "internal: feature rows per block of the pre-filter's pose bounds "
                                            "(cache-sized); the bounds are the same whatever it is",
    "grasplib.query.retrieval.PRESCREEN_STALL": "internal: the pre-filter's descriptor screening stops when a "
                                                "batch lowers the threshold less than this; speed only, results "
                                                "exact whatever it is",
    "grasplib.query.retrieval.REACH": "internal: how far (x the K-th best score) the pre-filter's bounded "
                                      "searches look; speed only, results exact whatever it is",
    "grasplib.library.checksum._CHUNK": "internal: read buffer of checksums",
    "grasplib.library.checksum.PRUNE_EVERY": "internal: how often writing a verified stamp prunes the folder",
    "grasplib.library.snapshot._MAP_MIN_BYTES": "internal: index arrays this large are memory-mapped, smaller "
                                                "ones copied (the same values)",
    "grasplib.library.snapshot._BULK_AFTER": "internal: records read one by one before a snapshot reads the "
                                             "whole table (the same records either way)",
    "grasplib.query.pipeline._EPS_DIRECTIONS": "internal: fixed directions bounding epsilon from above "
                                               "(lazy ranking; the order is exact whatever the bound)",
    "grasplib.query.pipeline._EPS_FACETS": "internal: facet normals per computed hull reused as epsilon bounds "
                                           "(lazy ranking; exact order)",
    "grasplib.query.pipeline._EPS_SLACK": "numerical: margin keeping a rounded epsilon bound above the exact "
                                          "value",
    "grasplib.query.pipeline._EPS_RAY_STEPS": "internal: ray-shooting LPs tightening an epsilon bound before a "
                                              "hull (lazy ranking; the order is exact whatever the bound)",
    "grasplib.raster._CHUNK_SAMPLES": "internal: rasteriser work block (bounds its memory to ~150 MB)",
    "index.weights.DEN_BLOCK": "internal: rows counted per block (progress and memory; counts are exact)",
    "index.weights._FEW_POSES": "internal: switch-over from numpy to the compiled kernel",
    "grasplib.query.cluster.LAZY_FIT_BATCH": "internal: fits measured per lazy leader-search step (same leaders)",
    "grasplib.query.refine._SWEEP_BLOCK": "internal: settling sweep steps measured per field search (the "
                                          "values read are the same whatever it is)",
    "grasplib.proximity.FIELD_LEAFSIZE": "internal: k-d tree leaf size of the fields (the same nearest sample)",
    "grasplib.proximity._LOOKUP_CHUNK": "internal: points per block of grid lookups (cache-sized)",
    "grasplib.features._PAIR_BLOCK": "internal: point pairs per block of the pair features (cache-sized)",
    "grasplib.counting._THREADS": "internal: the thread count set_threads() chose (state, not a setting)",
    "grasplib.author.fingers.PATH_CHUNK": "internal: closing-path poses evaluated per batch (same results)",
}

#: Module-level tunables still to be folded into Params (none left; a new one is listed here with its owner
#: until it is folded, and docs/architecture.md shows it as "still to fold").
PENDING: dict[str, str] = {}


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
    eps_edge: float = 0.5 * CM  #: m, triangle edge-length tolerance
    eps_angle: float = 0.5  #: rad, triangle normal-angle tolerance
    max_alignments_per_pose: int = 2000  #: cap on accepted transforms kept per pose (memory bound)

    # --- pruning (§7) ---
    contact_dist: float = 1.0 * CM  #: every contact within this of the surface
    contact_angle: float = 1.0  #: rad, contact normal vs surface normal
    penetration: float = 1.0 * CM  #: max skin penetration (A11: OCR illegible, 1 cm most likely)

    # --- clustering (§8) ---
    cluster_min_alignments: int = 8  #: poses with this many alignments or fewer are not clustered
    cluster_k: tuple[int, ...] = (2, 3, 4)  #: candidate k for Krzanowski-Lai (A12)
    kmeans_n_init: int = 10  #: k-means++ restarts per k

    # --- refinement (§9, A14) ---
    ik_damping: float = 0.1  #: damped least squares lambda (m), for the IK's Jacobian pseudo-inverse
    ik_max_step: float = 2 * DEG  #: rad per joint per iteration
    ik_max_iter: int = 100  #: IK iterations at most
    ik_tol: float = 0.1 * CM  #: stop when all residuals are under 1 mm
    ik_too_far: float = 0.5 * CM  #: contacts farther than this at the start are left alone
    #: m: skin depths under this (the fast distance field's error) count as none in the alignment's fit
    fit_depth_floor: float = 0.1e-3
    ik_limit_window: float = 20 * DEG  #: joint limits = anatomical ROM  ∩  captured ± this

    # --- quality (§10, A15-A19) ---
    friction: float = 1.0  #: Coulomb mu (A15)
    pyramid_sides: int = 4  #: edges of the linearised friction cone (pyramid) per contact
    task_tilt: float = 20 * DEG  #: "near vertical" tilt of the four side directions (A16)
    task_up: tuple[float, float, float] = (0.0, 0.0, 1.0)  #: "up" in the object frame (YCB and datasets/: +z)
    gravity: float = 9.81  #: m/s^2
    palm_contacts: str = "exclude"  #: "exclude" or "cap" (A18)
    palm_force_cap: float = 50.0  #: N, normal force cap when palm_contacts == "cap"
    min_quality: float = 0.0  #: candidates with Q <= this are dropped by task-based pruning
    pour_lever: float = 5 * CM  #: m, the weight's lever arm off the grasp in the "pour" task (not a paper number)
    saturation_tol: float = 1e-6  #: a tendon with activation above 1 - this is reported as saturated

    # --- ingest ---
    contact_threshold: float = 0.4 * CM  #: a site within this of the surface (or inside it) is a contact
    ingest_limit_tolerance: float = 10 * DEG  #: captured angles further past a joint limit are refused
    mapping_residual_warning: float = 10 * DEG  #: rad; a mapped joint rotation's residual above this is reported
                                                #: (a mapping file's [capture] residual_warning overrides it)

    # --- analytics ---
    similarity_group_threshold: float = 0.25  #: average-linkage cut of the confusion distance (within 25 %)

    # --- marker and joint-position captures (ingest/markers, ingest/joints; docs/ingest.md) ---
    marker_resolution: float = 1e-6  #: m, marker positions are rounded to this on reading (TSV and C3D agree)
    marker_fit_sigma: float = 0.005  #: m, typical marker misfit (skin motion, offsets): the unit of every prior
    marker_smooth_speed: float = 0.5  #: m/s, wrist movement the smoothness term allows (per frame: / rate)
    marker_smooth_angular_speed: float = 10.0  #: rad/s, wrist and joint rotation the smoothness term allows per frame
    marker_posture_sigma: float = 1.5  #: rad, weak prior pulling joint angles no marker constrains toward the zero pose
    marker_penetration_sigma: float = 0.0005  #: m, tolerance of the soft-object clamp (contact sites inside the mesh)
    marker_max_iterations: int = 60  #: solver evaluations per frame at most
    marker_window: float = 0.15  #: s, frames fitted before a grasp frame (warm start and smoothing)
    marker_calibration_frames: int = 12  #: frames fitted jointly to calibrate the hand scale and palm-marker placement
    marker_calibration_iterations: int = 40  #: solver evaluations of the calibration at most
    marker_calibration_offset_sigma: float = 0.02  #: m, prior spread of the palm markers' placement correction
    marker_calibration_rotation_sigma: float = 0.35  #: rad, prior spread of the palm markers' rotation correction
    marker_calibration_finger_sigma: float = 0.005  #: m, prior spread of each finger marker's offset correction
    marker_scale_min: float = 0.7  #: smallest subject hand scale accepted (else refused: a units mistake)
    marker_scale_max: float = 1.4  #: largest subject hand scale accepted
    #: m, marker residuals above this at a grasp frame are logged (all are labelled)
    marker_residual_warning: float = 0.015
    grasp_still_speed: float = 0.05  #: m/s, hand speed (relative to the object) below which the hand is still
    grasp_contact_band: float = 0.03  #: m, a (nail) fingertip marker this near the surface, or inside, is near
    grasp_min_fingers: int = 3  #: fingertip markers near the surface for a grasp frame
    grasp_min_duration: float = 0.2  #: s, shortest still-and-near episode that is a grasp
    grasp_max_gap: float = 0.1  #: s, longer breaks end a grasp episode (shorter ones: a marker lost for a moment)
    soft_max_depth: float = 0.04  #: m, deepest sinking of a site into a soft object's mesh that is clamped

    # --- queries ---
    seed: int = 0  #: seed of every random draw in a query
    #: threads a query uses (its tree queries and the poses aligned at once); 0: every core of the machine.
    #: No result depends on it.
    workers: int = 0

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

    # --- input limits and sanity (grasplib.inputs; docs/architecture.md "Reading inputs") ---
    input_max_bytes: int = 1 << 30  #: bytes: larger mesh or capture files are refused (1 GiB)
    input_max_text_bytes: int = 256 << 20  #: bytes: larger JSON / TOML / BVH / CSV files are refused
    input_max_depth: int = 64  #: nesting levels of JSON / TOML / BVH hierarchies and --region selectors
    input_max_digits: int = 18  #: digits of an integer literal in an input (more is refused as absurd)
    input_max_text: int = 4096  #: characters of one name, label or other text field
    mesh_min_size: float = 0.005  #: m: a mesh whose largest extent is below this is refused (units?)
    mesh_max_size: float = 2.0  #: m: ... or above this (not a hand-held object; override: --any-size)
    hand_reach: float = 0.30  #: m: contacts farther than this from the wrist are refused (units?)

    # --- index build (only index_den_sample changes a build: in INDEX_FIELDS; see docs/index.md) ---
    index_max_segments: int = 16  #: an update leaving more index segments than this compacts them into one
    prefilter_flat_max_poses: int = 200_000  #: descriptor search exhaustive (FAISS flat) up to this many poses
    prefilter_hnsw_m: int = 32  #: beyond it FAISS HNSW: graph degree ...
    prefilter_hnsw_ef: int = 128  #: ... and search breadth (efSearch; efConstruction is twice it)
    prefilter_recall_queries: int = 200  #: poses whose own features measure the HNSW recall@5 at build time
    #: poses ranked by the descriptors and scored exactly before the pre-filter's bound is applied, at least
    #: (4 x top otherwise; also its first batch after the bound; query-only, docs/index.md "The pre-filter")
    prefilter_candidates: int = 64
    #: fraction (0, 1] of pose features the denominators are counted against: 1 exact (default); below 1 an
    #: opt-in unbiased estimate (seeded Bernoulli sample, scaled by 1/fraction) whose error `index status` shows
    index_den_sample: float = 1.0
    #: pre-filter descriptor bins: k-means centres of the pose features, the dimension of the FAISS vectors
    #: (fewer when the library has fewer than prefilter_min_per_bin features a bin)
    prefilter_bins: int = 64
    #: m of feature space: side of a pre-filter feature cell (the bound's slack is at most side x sqrt(3)/2).
    #: Measured on a 10k-pose replica library (bleach query, K = 5): sides of 0.7 / 0.35 / 0.2 / 0.1 mm left
    #: 7333 / 3744 / 779 / 163 poses to score exactly in 1.67 / 1.25 / 0.46 / 0.62 s (docs/index.md)
    prefilter_cell: float = 0.0002
    prefilter_train_per_bin: int = 256  #: the bins' k-means is trained on at most this many features a bin
    prefilter_min_per_bin: int = 39  #: fewer training features a bin than this and fewer bins are fitted

    # --- other hands (MJCF import, retargeting: grasplib/hands) ---
    hand_import_skin_spacing: float = 0.9 * CM  #: m: skin sample spacing on an imported hand's capsules
    hand_import_site_proximal: float = 1 / 3  #: a phalanx's site _1 at this fraction of its capsule (0 = proximal)
    hand_import_site_distal: float = 2 / 3  #: ... and its site _2 at this fraction
    retarget_max_iter: int = 100  #: damped Gauss-Newton steps of contact-point IK at most
    retarget_damping: float = 1e-6  #: initial Levenberg-Marquardt damping, relative to the normal equations' diagonal
    #: the IK stops when no step lowers its cost at this damping (relative to the diagonal: steps of ~1/this of
    #: a gradient step): a stationary point, not a too-short search
    retarget_damping_max: float = 1e8
    retarget_tol: float = 1e-7  #: m: the IK stops when the RMS contact residual improves less than this
    retarget_restarts: int = 4  #: seeded random starting postures tried per retargeted grasp (plus 3 fixed)
    retarget_posture_weight: float = 1e-3  #: m/rad: 1 rad from the carried-over posture costs as 1 mm of contact
    retarget_penetration_weight: float = 1.0  #: 1 mm of skin inside the object costs as 1 mm of contact residual
    #: m: a retarget whose skin stays deeper than this inside the object after the clearance phase is refused
    retarget_max_penetration: float = 0.5 * CM
    retarget_normal_offset: float = 1.0 * CM  #: m: the points behind a site / above its contact that align normals
    retarget_normal_weight: float = 0.5  #: weight of those points (a site facing away costs 2 x offset x weight)

    # --- authoring (grasplib.author: GraspIt-style autograsp; not the paper's algorithm, none in INDEX_FIELDS) ---
    author_step: float = 1.0 * DEG  #: rad, joint step per closing increment (times the posture's rate)
    author_bisections: int = 6  #: halvings of a closing step to locate a first contact
    author_contact_gap: float = 0.0008  #: m, a segment touches when a skin point is this close to an obstacle
    author_palm_gap: float = 0.0015  #: m, the approach stops when the skin is this far from the object
    author_approach_step: float = 0.004  #: m, coarse step of the approach search
    #: m: the approach starts this far beyond the object's extent plus the hand's span (clear of the object)
    author_approach_clearance: float = 0.02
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
    #: parts a batch's candidates are refined and settled in, in threads (1: one call, the reference; more: each
    #: part's IK sums over the sites its own candidates target, its field searches' radius is its own: the
    #: answers may differ in the last bits: docs/query.md, Speed, session 6)
    refine_parts: int = 1
    refine_thumb_steps: int = 9  #: thumb CMC ab/adduction offsets tried where the thumb does not oppose (<2: off)
    refine_thumb_abduction: float = 40 * DEG  #: rad, those offsets span ± this
    #: rad, the thumb is turned when it opposes less than the check's angle + this
    refine_thumb_margin: float = 10 * DEG
    retrieve_min_valid: int = 1  #: retrieval goes on in batches of top_poses until this many candidates pass ...
    retrieve_max_poses: int = 20  #: ... (every check, Q > min_quality) or this many poses were aligned
    retrieve_per_object: int = 2  #: poses of one source object per retrieval batch at most (diversity)
    #: rank only the first pose (library order) of each group of near-copies (same object, region and hand, wrist
    #: within align_copy_distance and align_copy_angle, every joint within align_copy_joint: query.cluster.copy_groups):
    #: the poses aligned are distinct grasps, not copies of the best one (docs/query.md, "Near-copies")
    collapse_copies: bool = True
    #: skip aligning a retrieved pose that is a near-copy of one already aligned in this query (the same test);
    #: it still counts toward retrieve_max_poses. Moot with collapse_copies (no two leaders are near-copies)
    align_skip_copies: bool = False
    align_copy_distance: float = 0.3 * CM  #: m, wrist translation within which a pose is a near-copy ...
    align_copy_angle: float = 3 * DEG  #: rad, ... wrist rotation within which ...
    align_copy_joint: float = 1 * DEG  #: rad, ... and largest joint-angle difference within which
    quality_policy: str = "rank"  #: Q <= min_quality: "rank" (kept, after the others, by epsilon) or "drop"
    quality_cap: float = 1000.0  #: Q_rank of an LP unbounded along every task direction (Q = inf), and the cap
    dedup_distance: float = 1 * CM  #: m, a candidate whose wrist is this close (and ...
    dedup_angle: float = 10 * DEG  #: rad, ... this close in rotation) to a better one's is a duplicate
    #: tasks (comma-separated names) under which an underhand candidate ranks after the others ("": none):
    #: a person holds an object from the side or above, not cupped from below (docs/query.md "Ranking")
    rank_side_tasks: str = "hold"
    #: rad, underhand: the palm normal points up by more than this above horizontal and the wrist is below
    #: the centre of mass (along task_up)
    rank_underhand_angle: float = 45 * DEG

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
    #: an object this many times eval_sim_max_translation from its start has dropped: the run stops there
    eval_sim_drop_factor: float = 5.0
    eval_sim_max_rotation: float = 20 * DEG  #: rad, ... and turned less than this
    eval_sim_hulls: int = 16  #: convex pieces of the object's V-HACD decomposition at most (first try)
    eval_sim_max_hulls: int = 128  #: ... doubled (with the resolution) up to this while the pieces swallow the hand
    eval_sim_resolution: int = 50_000  #: V-HACD voxel resolution (first try; doubled with the hulls)

    # --- implementation thresholds (speed and memory only: no result depends on them; none in INDEX_FIELDS) ---
    prune_bounds_stride: int = 4  #: pruning's certain bounds first test every this-many-th skin point (early exit)
    query_threads_above: int = 50_000  #: points: k-d searches of smaller batches run in the calling thread
    #: points: while the refinement runs alone (one part), k-d searches of at least this many points use every
    #: worker (the poses' threads are done; otherwise the other cores idle through the settling's searches)
    refine_threads_above: int = 1_000
    field_sort_above: int = 20_000  #: points: larger nearest-sample batches are sorted into grid cells ...
    field_sort_cell: float = 1 * CM  #: m, ... this big before the k-d search (cache-friendly: ~2x when scattered)
    #: a library commit leaving more record segments than this compacts the library (each segment costs every
    #: snapshot read a few ms). The library writer takes no Params: it uses this default
    library_max_segments: int = 16
    #: m: without declared units, another unit making the mesh at least this large makes the file ambiguous (a
    #: 1.9-unit mesh is 1.9 m or 1.9 cm) and its units must be given. Mesh loading uses this default
    mesh_ambiguous_size: float = 1 * CM
    #: m: object markers farther than this from the mesh at their median frame: the marker set's to_mesh is
    #: suspect (a warning in the record's notes)
    marker_object_far: float = 5 * CM

    extra: dict = field(default_factory=dict, compare=False, hash=False)  #: free-form, not hashed

    def __post_init__(self):
        # validate once, at the boundary (a TOML file, a keyword), then every stage trusts the values
        for f in dataclasses.fields(self):
            if f.name == "extra":
                continue
            value = getattr(self, f.name)
            kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
            if kind.startswith("tuple"):
                if not isinstance(value, (tuple, list)) or isinstance(value, str):
                    raise TypeError(f"parameter {f.name} must be a list of numbers, got {value!r}")
                object.__setattr__(self, f.name, tuple(value))
                for v in value:
                    _check_number(f.name, v, "int" if "int" in kind else "float")
            elif kind in ("float", "int"):
                _check_number(f.name, value, kind)
            elif kind == "bool" and not isinstance(value, bool):
                raise TypeError(f"parameter {f.name} must be true or false, got {value!r}")
            elif kind == "str" and not isinstance(value, str):
                raise TypeError(f"parameter {f.name} must be a string, got {value!r}")

    def replace(self, **changes) -> "Params":
        """A copy with some fields changed (validated like the original).

        Parameters
        ----------
        **changes
            Field names and their new values, SI units.

        Returns
        -------
        Params
            The new parameters (unknown names raise ``TypeError``).
        """
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Every field except ``extra`` as a JSON-ready dict (tuples as lists).

        Returns
        -------
        dict
            Field name -> value, SI units (what ``--params`` files and stored indexes hold).
        """
        d = dataclasses.asdict(self)
        d.pop("extra")
        d["cluster_k"] = list(d["cluster_k"])
        d["task_up"] = list(d["task_up"])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Params":
        """Parameters from a dict of fields (the inverse of :meth:`to_dict`).

        Parameters
        ----------
        d : dict
            Field name -> value; missing fields keep their defaults.

        Returns
        -------
        Params
            The parameters (an unknown name raises ``TypeError``, a bad value ``TypeError`` / ``ValueError``).
        """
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
        """Hash of every field (stored with query results).

        Returns
        -------
        str
            16 hexadecimal digits of a SHA-256.
        """
        return _digest(self.to_dict())

    def index_hash(self) -> str:
        """Hash of the fields an index build depends on (:data:`INDEX_FIELDS`).

        Returns
        -------
        str
            16 hexadecimal digits of a SHA-256; a stored index whose hash differs is stale.
        """
        d = self.to_dict()
        return _digest({k: d[k] for k in INDEX_FIELDS})


def _check_number(name: str, value, kind: str) -> None:
    """``value`` is a real number of the field's kind (ints are floats too; booleans are neither) and not NaN."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral if kind == "int" else numbers.Real):
        raise TypeError(f"parameter {name} must be {'an integer' if kind == 'int' else 'a number'}, got {value!r}")
    if value != value:
        raise ValueError(f"parameter {name} must not be NaN")


def _digest(d: dict) -> str:
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=float).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


DEFAULT = Params()


def resolve_workers(workers: int) -> int:
    """Threads for ``Params.workers`` (0: the cores this process may use, at least 1)."""
    import os

    if workers > 0:
        return int(workers)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def describe() -> list[dict]:
    """One row per field: ``name``, ``default``, ``doc`` (its ``#:`` comment) and ``invalidates``.

    The documentation comes from this module's source, so the table in docs/architecture.md (written by
    ``python docs/make_params_table.py``) cannot drift from the code without a test noticing.
    """
    import inspect
    import re

    lines = inspect.getsource(Params).splitlines()
    docs: dict[str, str] = {}
    name = None
    above: list[str] = []  # "#:" lines just above a field document it (a long comment)
    for line in lines:
        m = re.match(r"^    (\w+): [^=]+=[^#]*(?:#:\s*(.*))?$", line)
        if m:
            name = m.group(1)
            docs[name] = " ".join(above + ([m.group(2).strip()] if m.group(2) else []))
            above = []
            continue
        m = re.match(r"^\s+#:\s*(.*)$", line)
        if m and name is not None and line.startswith("        "):  # a continued trailing comment
            docs[name] += " " + m.group(1).strip()
        elif m:
            above.append(m.group(1).strip())
            name = None
        else:
            name = None
            above = []
    rows = []
    for f in dataclasses.fields(Params):
        if f.name == "extra":
            continue
        if f.name in INDEX_FIELDS:
            inv = "the index (rebuild)"
        elif f.name in INGEST_FIELDS:
            inv = "records (re-ingest)"
        elif f.name in SPEED_FIELDS:
            inv = "nothing (speed only)"
        else:
            inv = "query / evaluate results only"
        default = getattr(DEFAULT, f.name)
        rows.append({"name": f.name, "default": repr(list(default) if isinstance(default, tuple) else default),
                     "doc": docs.get(f.name, ""), "invalidates": inv})
    return rows


def constants_table() -> str:
    """:data:`CONSTANTS` and :data:`PENDING` as a markdown table (the second block of docs/architecture.md)."""
    out = ["| module constant | why it is not a Params field |", "|---|---|"]
    for name, why in sorted(CONSTANTS.items()):
        out.append(f"| `{name}` | {why.replace('|', chr(92) + '|')} |")
    for name, why in sorted(PENDING.items()):
        out.append(f"| `{name}` | **still to fold** ({why.replace('|', chr(92) + '|')}) |")
    return "\n".join(out) + "\n"


def markdown_table() -> str:
    """The :func:`describe` rows as a markdown table (the block docs/architecture.md holds)."""
    out = ["| field | default (SI) | meaning, unit | a change invalidates |", "|---|---|---|---|"]
    for r in describe():
        doc = r["doc"].replace("|", "\\|")
        out.append(f"| `{r['name']}` | `{r['default']}` | {doc} | {r['invalidates']} |")
    return "\n".join(out) + "\n"

