# No joint disturbance, for `--include`: what a run does without eq. 79, whose envelope grows
# with time (|T_d| ~ t), so that a longer run meets a larger disturbance (docs/design.md).
disturbance: none
