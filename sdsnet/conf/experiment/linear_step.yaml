# @package _global_
# LinearPlant set-point steps with an input-gain mismatch (model A = 2 × true A, so D = I/2,
# sign-proper): SDS removes the steady-state error the static controller leaves. The plant's
# steps (Δt_c = 0.1 s), λ = 1 and Λ = 5 (Λ·Δt_c = 0.5) come from conf/task/linear.yaml.
defaults:
  - /schema/experiment@experiment: tracking
  - /protocol@experiment: linear_step
  - override /network: analytic
  - override /plant: linear
  - override /perturbation: mismatch

perturbation:
  model_scale:
    A: 2.0

experiment:
  name: linear_step
  cases:
    perfect_feedback: {model: exact, feedback: true, perturbed: false}
    approximate_feedback: {model: network, feedback: true, perturbed: true}
    approximate_no_feedback: {model: network, feedback: false, perturbed: true}
