# Parameters of `mpgpose synth OUT` (all optional; these are the defaults).
# Use with `mpgpose synth OUT --config configs/synth.yaml`; command-line options override.
# Lengths in metres (BOP files written in mm), angles in degrees.
synth:
  models: models          # BOP models/ folder with obj_XXXXXX.ply (+ texture) and models_info.json
  obj_ids: [1]            # objects placed in every frame (one instance each), ground truth in scene_gt.json
  frames: 6               # number of frames
  seed: 0                 # frame i draws from numpy default_rng([seed, i]): same seed, same bytes (same machine and lock)
  width: 640              # image size (px)
  height: 480
  fx: 600.0               # pinhole intrinsics (px), OpenCV axes; pixel centres at integers
  fy: 600.0
  cx: 319.5
  cy: 239.5
  dist_min: 0.4           # object centre depth range (m)
  dist_max: 1.2
  center_region: 0.6      # object centres project uniformly into this central fraction of the image
  distractors: 3          # random printed boxes (3-12 cm) scattered at 0.4 .. dist_max + 0.2 m
  occlusion_prob: 0.5     # probability of one box between the camera and a target, hiding part of it
  ambient_min: 0.25       # colour = albedo * (ambient + diffuse * max(0, n.l)), both uniform in a range,
  ambient_max: 0.55       # light direction random, from in front of the scene
  diffuse_min: 0.4
  diffuse_max: 0.9
  supersample: 2          # colour samples per pixel side (anti-aliasing)
  blur_max: 0.8           # Gaussian blur sigma uniform in [0, blur_max] px
  noise_min: 1.0          # additive Gaussian image noise sigma uniform in [noise_min, noise_max] grey levels
  noise_max: 3.0
  depth: true             # write depth/ (uint16 PNG, depth_mm = value * depth_scale)
  depth_scale: 0.1
  depth_noise_a: 0.0005   # depth noise sigma(z) = a + b z^2 (m): 0.7 mm at 0.4 m, 2 mm at 1 m
  depth_noise_b: 0.0015
  grazing_deg: 78.0       # no depth where the viewing ray meets the surface more obliquely than this
  edge_jump: 0.02         # a 3x3 depth step above this (m) is an edge ...
  edge_drop: 0.7          # ... whose pixels lose depth with this probability
  dropout: 0.003          # random depth dropout probability
  max_range: 3.0          # no depth beyond this (m)
  rgb: true               # write rgb/
  stereo: false           # write rectified left/ (= rgb camera) and right/ (moved +baseline along x)
  baseline: 0.06          # stereo baseline (m), recorded as "baseline" (mm) in scene_camera.json
  masks: true             # write mask_visib/IMID_INST.png
  image_format: png       # png (lossless) or jpg for colour images
  jpg_quality: 92
