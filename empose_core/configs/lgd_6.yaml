# empose experiment config (empose train --config lgd_6); see docs/training.md.
# LGD without RNN (the 'no RNN' ablation), 6 sensors: per-frame MLP initial estimate, otherwise
# the LGD RNN 6 settings (supplement Tab. 5/7).
extends: lgd_rnn_6
model:
  kind: lgd
