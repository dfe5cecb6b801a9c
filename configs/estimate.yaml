# mpgpose estimate — default settings (every value here equals the code default; a test checks).
# Pass your own copy with `mpgpose estimate ... --config FILE`. Lengths in metres, angles in degrees.
# Each key's [type and range] leads its comment (a test checks them against the code too):
# `number` = an integer or a decimal, finite; `integer` = a whole number (2.0 passes, 2.7 and
# true do not); `true/false` = a YAML boolean only ("no", 1 are rejected); `a | b` = one of
# these words; [a, b] and (a, b] include / exclude the end. A wrong type, a value out of range
# or an unknown key (the nearest valid one is named) stops `mpgpose estimate` before anything is
# written: one line naming the file, the key, the value and what was expected, exit code 2.
#
# Settings are grouped in sections, one idea each (mpgpose/pipeline/config.py, one dataclass
# per section); omitted keys and sections keep their defaults. The flat keys of before
# (`edge_p_wrong`, ...) are still read for one release, with one warning line each naming the
# new `section.key` (table in docs/estimate.md); one setting written both ways is an error.

# ---------------------------------------------------------------- frame loading (RGB-D depth)
# These stay at the top level: they are the frame loader's (mpgpose/pipeline/frames.py).
depth_noise:
  sigma0_m: 0.0005          # [number > 0] depth standard deviation at zero range
  k_per_m: 0.0015           # [number >= 0] plus k z^2 (range-dependent part):
                            # sigma_z = sigma0 + k z^2
rectify_alpha: 0.0          # [number in [0, 1]] raw stereo pairs: free scaling of the rectification
                            # (0 = valid pixels only)
min_detection_score: 0.0    # [number] --detections: ignore detections scoring below this
# (stereo matcher settings: configs/stereo.yaml; add a `stereo:` mapping here to override them)

# ---------------------------------------------------------------- feature sources
features: [auto]            # [non-empty list of strings from sift | oriented_points | edges |
                            # points | auto, each once] sources fused for every object (merged,
                            # most distinctive first), or [auto] (alone; also written auto):
                            # per object and frame, sift when the model has taught descriptors,
                            # plus oriented_points when sift finds fewer than 3 matches in the
                            # object's region and the region has depth; never oriented_points
                            # without a region (--gt-boxes / --detections): its search would
                            # cover the whole image. Each object's mixture.json meta records the
                            # choice (sources). Rule and measurements: docs/estimate.md
                            # sift = SIFT keypoints matched to the taught descriptors
                            # oriented_points = oriented surface points from depth (FPFH/PPF)
                            # edges = 3-D edges from LSD segments and depth (below)
                            # points = the SIFT matches as bare 3-D points (below)

# ---------------------------------------------------------------- forward reasoning
reasoning:
  consensus_seed_features: 24  # [integer >= 0] fusion order: the hypotheses of this many most
                               # distinctive features are candidate poses; the one most features
                               # support goes first with its supporters (docs/reasoning.md; 0:
                               # distinctiveness order only)
  consensus_max_candidates: 256  # [integer >= 1] ... at most this many candidate poses (their
                                 # cost: candidates x components; SIFT features have 1-3
                                 # components, oriented-point rings ~100)
  min_features: 8             # [integer >= 0] never stop before this many
  stop_mode_weight: 0.9       # [number in [0, 1]] stop when the dominant component holds this
                              # much weight ...
  stop_rot_sd_deg: 0.5        # [number >= 0] ... its rotation sd (from Sigma_rr) is below this ...
  stop_trans_sd_m: 0.001      # [number >= 0] ... and its largest translation sd is below this
  prune_mass: 0.001           # [number in [0, 1)] reduction after each step: weight moved to the
                              # uniform by pruning
  merge_distance: 0.5         # [number >= 0] merge components closer than this (Mahalanobis)
  max_components: 32          # [integer >= 1] cap after each step

# ---------------------------------------------------------------- uniform components
# Every feature's mixture has a uniform component (the chance its match is wrong), uniform in
# rotation and in this translation box.
uniform:
  box_min: [-1.5, -1.5, 0.1]  # [list of 3 numbers] translation box of the uniform components
                              # (camera frame)
  box_max: [1.5, 1.5, 3.0]    # [list of 3 numbers] (each > box_min)

# ---------------------------------------------------------------- shared errors
# Errors common to all features of a frame (taught-position errors, keypoint-localization and
# depth biases) do not average out as features are fused.
shared_error:
  covariance_inflation: 1.0   # [number > 0] multiply every feature's covariance by this
                              # (tempering for errors that features share). On 100 generated
                              # frames: 1 -> coverage90 0.58, 2 -> 0.67, 3 -> 0.64
                              # (benchmarks/pipeline.py); the misses are mostly frames with a
                              # confidently wrong mode, which inflation does not cure.
  # The covariance diag(tan^2(rot/2) I3, trans^2 I3) is added to every component of the final
  # posterior. Measured on 100 generated frames: the fused translation was overconfident
  # (err/sd rms 1.1-1.4 per axis) while single features were over-dispersed; 0.2 deg / 0.4 mm
  # brings the coverage of the 90 % region among correct frames from 0.65 to ~0.98
  # (docs/estimate.md). Oriented points add their own (oriented_points: shared_*).
  rot_deg: 0.2                # [number >= 0] rotation sd (deg)
  trans_m: 0.0004             # [number >= 0] translation sd (m)

# ---------------------------------------------------------------- depth check of hypotheses
# Before fusion, every pose hypothesis of every feature is checked against the depth image
# (mpgpose/sensors/depth_check.py): model surface points predicted visible whose measured depth
# lies more than max(tol_m, 3 sd of that depth) BEHIND them are violations (the camera sees
# through the object); within it they are consistent. The hypothesis' log weight gets
# n_eff * (support * consistent fraction - violation fraction).
depth_check:
  enabled: true               # [true/false]
  samples: 400                # [integer >= 1] model surface samples (fixed seed: reproducible)
  tol_m: 0.015                # [number > 0] consistency tolerance (m); hypotheses are a few
                              # degrees off
  n_eff: 10.0                 # [number >= 0] effective independent depth observations per
                              # hypothesis
  support: 0.0                # [number >= 0] weight of the consistent fraction c (depth agrees
                              # within the tolerance):
                              # log weight += n_eff (support c - violation fraction).
                              # 0.5 measured: 100 generated frames recall 0.896 (0: 0.906),
                              # samples unchanged; a wrong pose on a background plane is as
                              # "consistent" as the right one, so support does not separate them
  window_px: 3                # [integer >= 0] a violation needs the depth behind the object in
                              # the whole (2r+1)^2 window (misregistered silhouettes are not
                              # violations)
  max_incidence_deg: 75.0     # [number in (0, 90]] points seen more obliquely are not checked
                              # (grazing depth and its prediction are unreliable)

# ---------------------------------------------------------------- shape symmetries
# Rotational symmetries of the mesh's shape (objects/shape_symmetry.py; depth cannot tell those
# poses apart, whatever the print says).
shape_symmetry:
  enabled: true               # [true/false] the depth check samples the surface symmetrically,
                              # and oriented points get one hypothesis per symmetric pose
  tol_frac: 0.01              # [number > 0] surface distance (x diameter) a shape symmetry may
                              # leave

# ---------------------------------------------------------------- twins (pipeline/twins.py)
# After verification, each of the posterior's heaviest components gets its shape twins: the
# mesh's exact symmetries that models_info does not list and its near-symmetries (mean surface
# distance within near_tol_frac x diameter; turns about an axis the shape is nearly round about,
# every ring_step_deg, are a ring). Each family keeps its weight, split by the tempered depth
# likelihood n_eff (support c - v) plus the SIFT features' log density at each twin: depth
# differences within the sensor's noise do not pick a twin; texture decides where it is matched.
twins:
  enabled: true               # [true/false]
  near_tol_frac: 0.012        # [number > 0] mean surface distance (x diameter) a near-twin may add
  ring_step_deg: 30.0         # [number in (0, 180]] turn between candidate twins about an axis
  n_eff: 10.0                 # [number >= 0] tempering of the depth term (as depth_check.n_eff)
  max_modes: 4                # [integer >= 1] heaviest components that get twins
  min_weight: 0.01            # [number in [0, 1]] ... only those above this x the heaviest's
  sift: true                  # [true/false] SIFT features' density decides between twins

# ---------------------------------------------------------------- verification of the mode
# After fusion, the dominant mode is checked the same way (its pose is sharp by then). If more
# than max_violation of the object's predicted-visible surface lies in front of the measured
# depth, the mode is rejected: the features that supported it are set aside and reasoning runs
# again on the others (at most `attempts` times). Every component of the final posterior then
# gets -n_eff * (violation fraction) on its log weight, against the uniform component (a
# posterior whose modes all contradict the depth says "unknown").
verification:
  max_violation: 0.15         # [number in [0, 1]]
  attempts: 2                 # [integer >= 0]
  n_eff: 100.0                # [number >= 0]

# ---------------------------------------------------------------- appearance of each mode
# In verification, before the dominant mode is picked, every mode is also weighed by guided
# matching (pipeline/appearance_check.py): the taught SIFT features are projected at the mode's
# pose; those that should be seen (in the image, facing the camera within their view cone, at
# least size_bins_px[0] px across, not hidden behind the measured depth) are looked for near
# their pixel. Each expected feature adds log(p_d/p_fa) when found, log((1-p_d)/(1-p_fa))
# when not, per predicted-size bin; weight tempers the sum; only differences between modes
# count (the best mode's mass against the uniform is left as it was). p_d / p_fa measured on
# 30 generated frames (seed 202, RGB-D depth): benchmarks/pipeline.py --appearance-rates.
appearance:
  enabled: true               # [true/false]
  weight: 0.5                 # [number in [0, 1]] tempering of the summed log likelihood ratio
  size_bins_px: [2.0, 3.0, 5.0, 8.0]  # [list of 4 numbers > 0] lower edges of the predicted
                              # keypoint-diameter bins (px, increasing); smaller: not expected
  p_detect: [0.245, 0.204, 0.133, 0.080]  # [list of 4 numbers in (0, 1)] P(found | true pose)
  p_false: [9.7e-5, 7.5e-5, 1.5e-4, 1.1e-3]  # [list of 4 numbers in (0, 1)] P(found | wrong pose)
  max_desc_dist: 0.5          # [number > 0] RootSIFT L2 distance of a guided match
  radius_sd: 2.0              # [number >= 0] search radius: this many projected pixel sds
  min_radius_px: 3.0          # [number >= 0] ... at least (px)
  max_radius_px: 10.0         # [number >= 0] ... at most (px)

# ---------------------------------------------------------------- texture of each mode
# After the twins step, models with a texture or vertex colours: the texture is rendered at
# candidate poses of each heavy mode (turns about the model's ring axis, one symmetry period,
# every scan_step_deg, times its discrete shape twins) and compared with the image by the
# zero-mean normalized correlation of intensity gradients over the pixels the candidate puts
# the object on, seen and inside the region (pipeline/texture_check.py). Log likelihood
# -0.5 (n / pixels_per_sample) log(1 - rho^2) per candidate (n compared pixels); each mode's
# mass is redistributed over its candidates and merged into one component per peak; only the
# modes' differences count against the uniform. Skipped when gate_sift_support SIFT features
# support the mode (SIFT is texture evidence already). docs/estimate.md, "Texture check".
texture:
  enabled: true               # [true/false]
  scan_step_deg: 5.0          # [number in (0, 90]] turn between candidates about the ring axis
  pixels_per_sample: 200.0    # [number > 0] compared pixels counted as one independent sample
                              # (tempering; measured on generated frames, not data_samples)
  blur_px: 1.0                # [number >= 0] Gaussian blur sigma of both sides before comparing
  max_shift_px: 6             # [integer >= 0] image shift searched for each mode (its position
                              # from depth is a few px off at a metre)
  max_pixels: 3000            # [integer >= 100] compare at a coarser grid above this many px
  max_modes: 3                # [integer >= 1] heaviest modes checked
  min_weight: 0.01            # [number in [0, 1]] ... only those above this x the heaviest's
  gate_sift_support: 6        # [integer >= 1] skip when this many SIFT features support the mode
  vertex_colors: false        # [true/false] also check meshes coloured per vertex (scanned; off:
                              # on LM-O it turned the can end over end, docs/estimate.md)

# ---------------------------------------------------------------- SIFT and matching ("sift")
sift:
  contrast_threshold: 0.04    # [number >= 0] OpenCV SIFT contrast threshold
  match_ratio: 0.7            # [number in (0, 1]] Lowe ratio (RootSIFT); symmetric copies are not
                              # rivals
  match_method: exact         # [exact | flann] nearest taught descriptors: exact (exhaustive) or
                              # flann (OpenCV randomized KD-trees, approximate: ~3x faster
                              # matching, see docs/estimate.md for what it costs in accuracy)
  flann_trees: 4              # [integer >= 1] flann: randomized KD-trees (built once per model,
                              # seeded)
  flann_checks: 128           # [integer >= 1] flann: leaves visited per query (more: closer to
                              # exact, slower)
  max_features: 60            # [integer >= 1] fuse at most this many matches (most distinctive =
                              # lowest ratio first; "points" uses the same matches)
  outlier_fraction: 0.0       # [number in [0, 1]] experiments only: replace this fraction of
                              # each frame's matches by surely wrong ones (seeded by scene_id,
                              # im_id); 0 = off
  outlier_seed: 0             # [integer >= 0] experiments only: another draw of which matches
                              # are replaced

# ---------------------------------------------------------------- keypoint sensor model
# A matched SIFT keypoint with the depth around it -> a pose mixture (sensors/keypoint.py).
keypoints:
  depth_window_px: 2          # [integer >= 0] depth at a keypoint: median of a (2r+1)^2 window
  max_depth_spread_m: 0.01    # [number > 0] drop keypoints whose window spans a depth edge (20-80
                              # % range; at least 4 sigma_z is always allowed)
  pixel_sd_px: 1.0            # [number > 0] keypoint localization sd (px): lateral part of the
                              # 3-D point covariance (edges use it too)
  angle_sd_deg: 12.0          # [number > 0] rotation about the normal: sd of the keypoint
                              # orientation
  normal_window_px: 6         # [integer >= 1] plane fit for the surface normal: (2r+1)^2 depth
                              # window
  normal_sd_min_deg: 4.0      # [number > 0] floor of the normal tilt sd
  normal_fit_iterations: 2    # [integer >= 0] plane fit (in inverse depth, exact for a plane):
                              # Huber re-weightings
  normal_sd_margin: 2.0       # [number > 0] normal tilt sd = this x the fit's propagated sd
                              # (correlated depth errors and curvature inside the window)
  normal_max_tilt_deg: 80.0   # [number in (0, 90]] fitted normals tilted more than this from the
                              # view ray are not trusted
  cone_prior_deg: 20.0        # [number > 0] no usable plane fit: normal faces the camera, tilt
                              # sd = this (seed's cone)
  p_wrong: 0.25               # [number in [0, 1]] weight of each keypoint (and "points")
                              # feature's uniform component (chance the match is wrong)
  split_tolerance: 1.0e+9     # [number > 0] composition with the taught transform: no
                              # splitting. Linearizing at the feature's own mean is exact there,
                              # the posterior concentrates near it, and splitting multiplies
                              # components without a gain here.

# ---------------------------------------------------------------- point-only features ("points")
# The SIFT matches as bare 3-D points, orientation unknown: a covering of SO(3) (sensors/point.py).
points:
  rotations: 60               # [integer >= 1] components per point: 60 = the icosahedral group
                              # (most uniform), other counts use a super-Fibonacci spiral

# ---------------------------------------------------------------- edge features ("edges")
# 2-D LSD segments lifted to 3-D with the depth beside them (mpgpose/perception/edges.py), kept
# only on real 3-D edges (a crease between two measured faces, or a silhouette against a farther
# surface); each matched to every model edge it may be, both senses -> a mixture (docs/estimate.md).
edges:
  min_length_px: 20.0         # [number >= 0] shortest LSD segment used (px)
  min_length_m: 0.015         # [number >= 0] shortest 3-D segment used (m)
  offset_px: [3, 8]           # [list of 2 integers >= 1] depth strips beside the segment: first
                              # and last offset (px)
  min_crease_deg: 20.0        # [number in [0, 180]] both sides at one depth: a crease only if
                              # their normals differ this much
  depth_jump_m: 0.01          # [number > 0] sides whose depths at the edge differ more
                              # (and > 4 sigma_z): silhouette
  plane_rms_m: 0.003          # [number > 0] largest plane-fit rms of a side (beyond 2 sigma_z)
                              # that supports an edge
  use_normals: true           # [true/false] rotation about the edge axis from the measured face
                              # normals; false: centred on the direction to the camera with sd
                              # axis_sd_deg
  axis_sd_deg: 45.0           # [number > 0] sd of the rotation about the edge axis without
                              # normals
  axis_sd_min_deg: 8.0        # [number > 0] floor of that sd when measured from the normals
  dir_sd_min_deg: 1.5         # [number > 0] floor of the tilt sd of the 3-D direction
  along_sd_min_m: 0.003       # [number > 0] floor of the sd along the edge (the rest:
                              # (L_model - L_visible)/sqrt(12))
  length_tolerance: 0.15      # [number >= 0] a visible length l fits model edges with
                              # l <= L (1 + this) + 5 mm
  p_wrong: 0.5                # [number in [0, 1]] uniform weight of each edge feature (clutter
                              # makes many edges wrong)
  rank_base: 0.6              # [number in [0, 1]] fusion rank:
                              # base + (1 - base)(1 - l / longest model edge), in [0, 1]
  max_features: 20            # [integer >= 1] use at most this many edges per object (longest
                              # first)
  split_tolerance: 1.0        # [number > 0] composition with the edge-to-object transform:
                              # split components whose rotation spread x lever arm bends the
                              # translation this much (a 45 deg sd about the axis needs it; the
                              # ~8 deg from normals rarely splits)

# ---------------------------------------------------------------- oriented surface points ("oriented_points")
# Depth only, for texture-poor objects (pipeline/oriented_source.py, docs/realdata.md).
oriented_points:
  voxel_frac: 0.05            # [number > 0] voxel of scene and model oriented points = this x
                              # diameter
  fpfh_radius_frac: 0.2       # [number > 0] FPFH radius = this x diameter
  normal_radius_vox: 1.5      # [number > 0] scene normals: PCA over this many voxels
                              # (full-resolution depth)
  min_points: 10              # [integer >= 1] fewer scene oriented points in the region: no
                              # features
  ppf_angle_deg: 12.0         # [number in (0, 180]] point-pair feature angle bins (distance
                              # bins = one voxel)
  ppf_alpha_bins: 30          # [integer >= 1] bins of the rotation about the normal in the
                              # voting
  ppf_max_per_bin: 256        # [integer >= 1] model pairs kept per PPF bin (flat faces fill a
                              # few bins; 64 lost the eggbox on the LM-O frame, unlimited made
                              # voting 10x slower)
  ref_step: 3                 # [integer >= 1] every n-th scene point is a voting reference point
  peaks: 2                    # [integer >= 1] pose hypotheses per reference point
  fpfh_knn: 0                 # [integer >= 0] > 0: a reference point votes only for its k
                              # nearest model points in FPFH space (0 = all; 30 or 100 gave the
                              # same LM-O result, no faster)
  support_tol_m: 0.01         # [number > 0] hypothesis check: model point agrees with the depth
                              # within this
  violation_weight: 2.0       # [number >= 0] score = agreeing points - this x points the camera
                              # sees through
  refine: 8                   # [integer >= 1] best hypotheses refined by point-to-plane ICP,
                              # then re-scored
  icp_iterations: 30          # [integer >= 0] ICP iterations per stage (correspondence 0.05 d,
                              # then 0.02 d)
  hypotheses: 2               # [integer >= 1] scene points also matched under up to
                              # this many - 1 other refined poses (score >= frac x best,
                              # > 0.1 d apart): a mode per pose, until the fused evidence
                              # decides (on LM-O it always did: same modes as 1)
  alt_score_frac: 0.8         # [number in [0, 1]] ... the score they need, as a fraction of the
                              # best one's
  assoc_tol_m: 0.01           # [number > 0] scene point matched to the nearest model point
                              # within this ...
  assoc_normal_deg: 45.0      # [number in (0, 180]] ... whose normal agrees within this
  point_sd_m: 0.003           # [number > 0] floor of the point sd along the normal (sensor
                              # noise, bias, mesh)
  tangent_sd_frac: 0.5        # [number > 0] point sd across the normal = this x voxel (which
                              # model point)
  normal_sd_deg: 20.0         # [number > 0] tilt sd of a measured normal (PCA normals near
                              # silhouettes are biased; 10 pulled the fused rotation off the ICP
                              # fit, 40 split the rings)
  ring: 12                    # [integer >= 1] components of a single point's ring about its
                              # normal
  ring_sd_frac: 0.5           # [number > 0] their rotation sd about the normal = this x spacing
                              # (overlap)
  pairs: 4                    # [integer >= 0] pairs of matched points fused first (rotation
                              # pinned)
  p_wrong: 0.25               # [number in [0, 1]] weight of each oriented-point feature's
                              # uniform component
  max_features: 120           # [integer >= 1] features per object (pairs + rings, spread by
                              # farthest points; 40 -> 120 brings the fused mode closer to the
                              # ICP fit, +0.5 s)
  # All of a frame's oriented points are matched under one refined pose (one association), so
  # that pose's error is common to them. Measured on generated frames (docs/realdata.md): the
  # fused translation was 4x overconfident. When oriented points are among the fused features,
  # the larger of these and shared_error's is added to the posterior.
  shared_rot_deg: 0.2         # [number >= 0] rotation sd (deg)
  shared_trans_m: 0.0015      # [number >= 0] translation sd (m)
