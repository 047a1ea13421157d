# @package _global_
# debug=smoke: the smallest budgets that still run every stage of an experiment (for tests and for
# trying a new plant or network). Each experiment lists its own tiny budget as dotted-key overrides
# in experiment.smoke; this switch applies them and turns TensorBoard and figures off.
smoke: true
output:
  tensorboard: false
  figure: false
