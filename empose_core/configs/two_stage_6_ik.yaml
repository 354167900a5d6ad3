# empose experiment config (empose train --config two_stage_6_ik); see docs/two-stage.md.
# IK stage for 6-sensor two-stage models: the IK input is always the 22 joints, so this equals
# two_stage_12_ik except for the sensor set used to render the final estimate's sensors.
extends: two_stage_12_ik
model:
  sensors: "6"
