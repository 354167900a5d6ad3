# empose experiment config (empose train --config paper_birnn_6); see docs/training.md.
# Reference reproduction of birnn_6: paper normalisation (GT root, per window), no mask input,
# no measurement noise (only the per-sequence offset draw).
extends: birnn_6
model:
  normalisation: paper
  use_mask: false
data:
  noise: paper
