# @package _global_
# LinearPlant set-point steps with an input-gain mismatch (model A = 2 × true A, so D = I/2,
# sign-proper): SDS removes the steady-state error the static controller leaves.
defaults:
  - override /network: analytic
  - override /plant: linear
  - override /perturbation: mismatch

perturbation:
  model_scale:
    A: 2.0

controller:
  gain: 5.0          # Λ·Δt_c = 0.5
  speed_field:
    field_gain: 1.0

sim:
  dt: 0.01
  control_dt: 0.1

experiment:
  name: linear_step
  q0: [1.0, -1.0]
  setpoints: [[0.5, 0.5], [-0.5, 1.0]]
  phase_s: 10.0
  settle_threshold_pct: 2.0
  cases:
    perfect_feedback: {model: exact, feedback: true, perturbed: false}
    approximate_feedback: {model: network, feedback: true, perturbed: true}
    approximate_no_feedback: {model: network, feedback: false, perturbed: true}
