# empose experiment config (empose train --config lgd_rnn_12); see docs/training.md.
# LGD RNN, 12 sensors. Supplement Tab. 5 (LGD RNN 12) with the deploy choices.
extends: lgd_rnn_6
model:
  sensors: "12"
  num_iterations: 4
  input_dropout: 0.2
  mlp_dropout: 0.2
loss:
  pose_weight: 1.0
  shape_weight: 1.0
  fk_weight: 1.0
  recon_weight: 0.01
train:
  lr: 0.0001
