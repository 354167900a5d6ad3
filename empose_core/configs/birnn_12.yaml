# empose experiment config (empose train --config birnn_12); see docs/training.md.
# BiRNN baseline, 12 sensors; supplement Tab. 6.
extends: birnn_6
model:
  sensors: "12"
