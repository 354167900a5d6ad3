# empose experiment config (empose train --config resnet_6); see docs/training.md.
# ResNet baseline, 6 sensors: 5 residual blocks of 1024, shape head 256; supplement Tab. 6.
model:
  kind: resnet
  sensors: "6"
  normalisation: deploy
  use_mask: true
  hidden: 1024
  num_layers: 5
  shape_hidden: 256
  average_shape: true
loss:
  pose_weight: 1.0
  shape_weight: 1.0
  fk_weight: 10.0
  recon_weight: 0.0
data:
  source: generated
  window: 128
  batch_size: 16
  noise: realistic_dropouts
  offset_draw: sequence
train:
  lr: 0.0005
  epochs: 50
