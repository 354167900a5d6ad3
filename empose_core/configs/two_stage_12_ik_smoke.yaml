# empose experiment config (empose train --config two_stage_12_ik_smoke); see docs/two-stage.md.
# Tiny version of two_stage_12_ik for tests and smoke runs (seconds on a CPU); not for real training.
extends: two_stage_12_ik
model:
  hidden: 32
  num_blocks: 1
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
