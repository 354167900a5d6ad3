# empose experiment config (empose train --config two_stage_6_mapper); see docs/two-stage.md.
# Joint mapper for the 6-sensor set (as two_stage_12_mapper).
extends: two_stage_12_mapper
model:
  sensors: "6"
