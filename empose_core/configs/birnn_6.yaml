# empose experiment config (empose train --config birnn_6); see docs/training.md.
# BiRNN baseline, 6 sensors: 2 bidirectional LSTM layers of 256; supplement Tab. 6.
extends: resnet_6
model:
  kind: birnn
  hidden: 256
  num_layers: 2
  bidirectional: true
