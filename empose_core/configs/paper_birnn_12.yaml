# empose experiment config (empose train --config paper_birnn_12); see docs/training.md.
# Reference reproduction of birnn_12: paper normalisation (GT root, per window), no mask input,
# no measurement noise (only the per-sequence offset draw).
extends: birnn_12
model:
  normalisation: paper
  use_mask: false
data:
  noise: paper
