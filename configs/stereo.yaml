# Stereo matcher and error model of `mpgpose depth` (mpgpose/perception/stereo.py, docs/stereo.md).
# All optional; these are the defaults. Use with `mpgpose depth ... --config configs/stereo.yaml`;
# command-line options override. Disparities in px of the rectified left image.
stereo:
  min_disparity: 0          # smallest disparity searched (px)
  num_disparities: 128      # disparities searched, multiple of 16; range [min, min + num)
  block_size: 5             # odd matching block side (px)
  p1: 8.0                   # SGM penalty for 1 px disparity steps, x channels x block_size^2
  p2: 32.0                  # SGM penalty for larger steps, same units (p1 < p2)
  disp12_max_diff: 1        # OpenCV's internal integer left-right check (px); -1 disables
  uniqueness_ratio: 10      # % by which the best matching cost must beat the second best
  speckle_window_size: 100  # remove connected blobs of at most this many px (0 = off) ...
  speckle_range: 2          # ... whose disparity varies by at most this (px)
  pre_filter_cap: 63        # clip of the x-derivative prefilter
  mode: sgbm                # sgbm (5 paths), hh (8 paths), sgbm3way, hh4
  color: false              # match on colour instead of grey
  lr_check: true            # explicit sub-pixel left-right check (SGBM again on the mirrored pair)
  lr_max_diff: 1.0          # largest left-right disagreement kept (px)
  sigma_d: 0.25             # disparity sd floor sigma_d0 (px)
  lr_gain: 1.0              # sigma_d^2 = sigma_d0^2 + (lr_gain * |d_left - d_right|)^2
  pad_border: true          # pad by the search range so border columns get disparities too
  refine_iterations: 2      # Gauss-Newton sub-pixel refinement steps after SGBM (0 = off): removes
                            # the pull towards integer disparities that biases local plane fits
  refine_radius: 3          # refinement window (2r+1)^2 (px)
  edge_gain: 0.1            # sigma_d^2 += (edge_gain * disparity range of the 5x5 window)^2: depth
                            # edges and slanted surfaces are less sure
  ambiguity_gain: 1.0       # sigma_d += ambiguity_gain * max(0, ambiguity_ratio - rho) px, rho = the
                            # cost curve's peak ratio (best rival cost / chosen cost); 0 = skip the
  ambiguity_ratio: 1.5      # cost curve (saves a pass). rho >= ambiguity_ratio adds nothing (>= 1)
  fill_holes: true          # fill holes (occlusions, rejected pixels) along rows from the background
                            # (smaller-disparity) side; filled pixels are flagged and get a large sd
  fill_sd: 4.0              # sigma_d of a filled pixel: sqrt(fill_sd^2 + (fill_sd_gain * distance to
  fill_sd_gain: 0.3         # the nearest matched pixel)^2) px
