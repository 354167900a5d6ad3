# empose experiment config (empose train --config paper_resnet_12); see docs/training.md.
# Reference reproduction of resnet_12: paper normalisation (GT root, per window), no mask input,
# no measurement noise (only the per-sequence offset draw).
extends: resnet_12
model:
  normalisation: paper
  use_mask: false
data:
  noise: paper
