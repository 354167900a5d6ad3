# empose experiment config (empose train --config two_stage_12_ik); see docs/two-stage.md.
# Two-stage denoiser, stage two (supplement sec. 9): IK with learned gradient descent from the 22
# joints and their orientations to SMPL pose and shape, trained on ground-truth joints with Gaussian
# input noise (data.ik_noise_m / ik_noise_rad stand in for the joint mapper's errors).
model:
  kind: lgd_ik
  sensors: "12"
  normalisation: deploy
  hidden: 512
  num_blocks: 2
  num_iterations: 3
  step_size: 0.1
  mlp_dropout: 0.0
  average_shape: true
  use_gradient: true
  analytic_init: true       # start from the pose read off the mapper's joint orientations
loss:
  pose_weight: 1.0
  shape_weight: 1.0
  fk_weight: 1.0
  recon_weight: 0.01
data:
  source: generated
  window: 32
  batch_size: 12
  noise: none
  offset_draw: sequence
  ik_inputs: true
  ik_noise_m: 0.02
  ik_noise_rad: 0.1
train:
  lr: 0.0005
  epochs: 50
