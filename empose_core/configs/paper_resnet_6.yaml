# empose experiment config (empose train --config paper_resnet_6); see docs/training.md.
# Reference reproduction of resnet_6: paper normalisation (GT root, per window), no mask input,
# no measurement noise (only the per-sequence offset draw).
extends: resnet_6
model:
  normalisation: paper
  use_mask: false
data:
  noise: paper
