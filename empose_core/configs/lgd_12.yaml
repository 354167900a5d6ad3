# empose experiment config (empose train --config lgd_12); see docs/training.md.
# LGD without RNN, 12 sensors: LGD RNN 12 settings except lr 1e-3 (the released LGD 12 model's
# folder name says lr0.001, N4; reference-spec 5.4).
extends: lgd_rnn_12
model:
  kind: lgd
train:
  lr: 0.001
