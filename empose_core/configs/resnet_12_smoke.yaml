# empose experiment config (empose train --config resnet_12_smoke); see docs/training.md.
# Tiny version of resnet_12 for tests and smoke runs (seconds on a CPU); not for real training.
extends: resnet_12
model:
  hidden: 32
  num_layers: 2
  shape_hidden: 16
data:
  window: 8
  batch_size: 2
  pool_clips: 2
  clip_seconds: 8.0
  offset_subjects: 4
  num_workers: 0
train:
  steps: 3
  log_every: 1
  val_every: 2
  checkpoint_every: 2
val:
  batches: 1
  batch_size: 2
