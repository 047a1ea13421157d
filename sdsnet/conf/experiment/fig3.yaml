# @package _global_
# Seed paper Fig. 3, unconstrained reading (SPEC §1.6, decision 2): flows may go negative,
# the approximate model has γ̃ = γ/1.13.
defaults:
  - /schema/experiment@experiment: tracking
  - /protocol@experiment: fig3
  - override /plant: bioreactor
  - override /network: analytic
  - override /perturbation: mismatch

perturbation:
  model_scale:
    gamma: 0.8849557522123894   # 1/1.13

experiment:
  name: fig3
  cases:                                     # one batched rollout, one episode per case
    perfect_feedback: {model: exact, feedback: true, perturbed: false}
    approximate_feedback: {model: network, feedback: true, perturbed: true}
    approximate_no_feedback: {model: network, feedback: false, perturbed: true}
