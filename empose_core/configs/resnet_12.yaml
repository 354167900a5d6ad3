# empose experiment config (empose train --config resnet_12); see docs/training.md.
# ResNet baseline, 12 sensors; supplement Tab. 6.
extends: resnet_6
model:
  sensors: "12"
