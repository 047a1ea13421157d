# @package _global_
# Seed paper Fig. 3, unconstrained reading (SPEC §1.6, decision 2): flows may go negative,
# the approximate model has γ̃ = γ/1.13.
defaults:
  - override /network: analytic
  - override /perturbation: mismatch

perturbation:
  model_scale:
    gamma: 0.8849557522123894   # 1/1.13

experiment:
  name: fig3
  q0: [0.0737, 0.8760]                       # start state (c1, c2)
  setpoints: [[0.1287, 0.8688], [0.1737, 0.7978]]   # one set-point per phase
  phase_s: 50.0                              # seconds per phase
  settle_threshold_pct: 2.0                  # settle time: |e| stays below this (%)
  cases:                                     # one batched rollout, one episode per case
    perfect_feedback: {model: exact, feedback: true, perturbed: false}
    approximate_feedback: {model: network, feedback: true, perturbed: true}
    approximate_no_feedback: {model: network, feedback: false, perturbed: true}
