# Teaching parameters of `mpgpose teach` (all optional; these are the defaults).
# Use with `mpgpose teach models --config configs/teach.yaml`; command-line options override.
# (The oriented points' shape features, shape_features.npz, are stored for the estimator's default
# oriented_points settings unless `--no-shape-features`; they have no setting here: docs/models.md.)
teach:
  n_views: 80              # view directions on a Fibonacci sphere around the mesh centre
  distances: [0.45, 0.8]   # camera distances (m); every direction is rendered at each
  width: 640               # render size (px)
  height: 480
  focal_px: 600.0          # render focal length (px), principal point at the image centre
  supersample: 2           # samples per pixel side (anti-aliasing)
  ambient: 0.45            # shading: albedo * (ambient + diffuse * max(0, n.l)), head light
  diffuse: 0.6
  contrast_threshold: 0.03 # OpenCV SIFT contrast threshold
  margin: 1.0              # keypoint kept if the object covers a disc of margin * size px ...
  min_margin_px: 4.0       # ... and at least this radius (px) around it
  cluster_radius: 0.002    # detections closer than this (m) may be the same feature ...
  desc_threshold: 0.45     # ... if their unit descriptors differ by less than this (L2) ...
  max_dir_deg: 30.0        # ... their reference directions by less than this (deg) ...
  max_scale_ratio: 1.6     # ... and their scales by less than this factor
  min_obs: 2               # detections a cluster needs to become a taught feature
  max_view_angle_deg: 85.0 # detections seen more obliquely than this are dropped
