# empose experiment config (empose train --config paper_lgd_rnn_12); see docs/training.md.
# Reference reproduction of lgd_rnn_12: paper normalisation (GT root, per window), no mask input,
# no measurement noise (only the per-sequence offset draw), and the reference's hidden weight-1 reconstruction
# term in the loss (faithful_leaked_recon).
extends: lgd_rnn_12
model:
  normalisation: paper
  use_mask: false
  faithful_leaked_recon: true
data:
  noise: paper
