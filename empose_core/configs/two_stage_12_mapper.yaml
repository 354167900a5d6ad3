# empose experiment config (empose train --config two_stage_12_mapper); see docs/two-stage.md.
# Two-stage denoiser, stage one (supplement sec. 9): the joint mapper, a 2-layer LSTM from the 12 EM
# sensors to the 22 SMPL joints and their orientations, trained with random sensor removal for half a
# window (noise profile joint_mapper). causal: true = unidirectional, for live use (the shipped one);
# set model.causal=false for the supplement's offline BiRNN.
model:
  kind: joint_mapper
  sensors: "12"
  normalisation: deploy
  use_mask: true
  hidden: 512
  num_layers: 2
  bidirectional: true
  causal: true
  input_dropout: 0.1
loss:
  pose_weight: 0.1        # orientations: sum over joints of ||R - R_gt||_F
  fk_weight: 1.0          # joints: sum over joints of the Euclidean distance (m)
  shape_weight: 0.0
  recon_weight: 0.0
data:
  source: generated
  window: 64
  batch_size: 16
  noise: joint_mapper
  offset_draw: sequence
train:
  lr: 0.0005
  epochs: 50
