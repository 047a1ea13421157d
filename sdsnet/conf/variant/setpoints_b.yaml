# @package _global_
# Variant: another start and set-point pair inside the learnt boxes, moving mostly along c1 at high c2
# and then down in c2 at low c1.
experiment:
  q0: [0.08, 0.91]
  setpoints: [[0.18, 0.86], [0.12, 0.77]]
