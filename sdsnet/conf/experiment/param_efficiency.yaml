# @package _global_
# Tracking error at the end of each phase vs the number of units, with SDS and with the static
# controller alone, for each local approximator (the paper's "SDS relaxes the number of parameters
# required to achieve a given precision"). Every size learns with the same online budget on the
# nominal bioreactor and is evaluated on the Fig. 3 protocol on the nominal plant.
defaults:
  - learn_bioreactor
  - override /schema/experiment@experiment: param_efficiency

experiment:
  name: param_efficiency
  precision_pct: [1.0, 0.1]     # precisions whose unit counts are compared (max phase-end |e_c1|, %)
  train:
    episodes: 6
    eval_every: 0
    checkpoint_every: 0
  sweep:                        # network config -> the key that sets its size, and the values
    rbf: {key: units, values: [4, 9, 16, 64, 256]}     # RLS over units·(n+1) features: 256 is ~10 s
    cmac: {key: resolution, values: [2, 3, 4, 8, 16]}  # units = cells of the 16 tilings
    llm: {key: units, values: [4, 16, 64, 256]}
    pda: {key: units, values: [9, 16, 36, 64, 150]}
  cases:
    learned_feedback: {perturbed: false}
    learned_no_feedback: {perturbed: false}
    exact_feedback: {perturbed: false}
