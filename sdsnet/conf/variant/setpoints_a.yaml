# @package _global_
# Variant: the evaluation starts and moves elsewhere inside the learnt boxes (start box
# [0.07, 0.25] x [0.70, 0.92], set-point box [0.10, 0.20] x [0.76, 0.90]): from high c1 / low c2 to
# the opposite corner and back across the box.
experiment:
  q0: [0.22, 0.72]
  setpoints: [[0.11, 0.89], [0.19, 0.78]]
