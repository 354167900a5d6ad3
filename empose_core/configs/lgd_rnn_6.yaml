# empose experiment config (empose train --config lgd_rnn_6); see docs/training.md.
# LGD RNN, 6 sensors. Supplement Tab. 5 (LGD RNN 6) with the deploy choices: back-sensor
# normalisation, explicit mask input, EM noise + sensor dropouts. paper_lgd_rnn_6 is the reference setup.
model:
  kind: lgd_rnn
  sensors: "6"
  normalisation: deploy
  use_mask: true
  rnn_hidden: 512
  rnn_layers: 2
  hidden: 512
  num_blocks: 2
  num_iterations: 2
  step_size: 0.1
  input_dropout: 0.0
  mlp_dropout: 0.0
  average_shape: true
  use_gradient: true
loss:
  pose_weight: 10.0
  shape_weight: 1.0
  fk_weight: 0.1
  recon_weight: 0.01
data:
  source: generated
  window: 32
  batch_size: 12
  noise: realistic_dropouts
  offset_draw: sequence
train:
  lr: 0.0005
  epochs: 50
