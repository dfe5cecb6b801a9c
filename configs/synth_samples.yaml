# Settings shared by the committed data_samples/ sets (see scripts/make_data_samples.sh):
# the defaults of configs/synth.yaml, but JPEG colour and 1 mm depth steps to stay small.
synth:
  image_format: jpg
  jpg_quality: 90
  depth_scale: 1.0
  occlusion_prob: 0.6
