# @package _global_
# The gain study (SPEC §0.3, §2.2) on LinearPlant (A = I, B = [[-1, 1], [0, -2]]): SDS with a model
# whose perturbation factor is D = R(45°)·0.8 (sign-proper, λ_min(D + Dᵀ) = 1.13) follows a moving
# set-point q*(t) = (sin t, cos t); ultimate error max ‖q̇ − v(q)‖ over the last period vs Λ on a
# log–log plot, slope fitted for Λ ≥ 4 and Λ·Δt_c ≤ 0.35 (theory −1); where the discrete loop
# breaks. Then set-point steps with a sign-proper and an invertive D (rotation beyond 90°).
# Run: python scripts/analyze.py experiment=gain_study
defaults:
  - /schema/experiment@experiment: gain_study
  - override /plant: linear

controller:
  gain: 20.0                     # Λ of the sign check (Λ·Δt_c = 0.2); the study sweeps its own gains
sim:
  control_dt: 0.01               # s; both parts run Euler at the control interval

experiment:
  name: gain_study
  study:
    rotation_deg: 45.0           # D = R(θ) diag(scale)
    scale: [0.8, 0.8]
    gains: [4.0, 5.657, 8.0, 11.31, 16.0, 22.63, 32.0, 50.0, 75.0, 100.0, 125.0, 150.0, 175.0, 200.0, 250.0]
    control_dt: ${sim.control_dt}
    duration_s: 8.0              # > one period 2π/ω
    amplitude: 1.0
    omega: 1.0                   # rad/s
    field_gain: 1.0              # λ in v = λ (q* − q)
    fit_max_lambda_dt: 0.35
    fit_min_gain: 4.0
  sign_check:
    gain: ${controller.gain}
    control_dt: ${sim.control_dt}
    duration_s: 20.0             # two set-point phases of 10 s
    setpoints: [[0.5, 0.5], [-0.5, 1.0]]
    field_gain: 1.0
    factors:
      sign_proper: {rotation_deg: 45.0, scale: [0.8, 0.8]}     # D + Dᵀ = 1.13 I > 0
      invertive: {rotation_deg: 100.0, scale: [1.0, 2.0]}      # D + Dᵀ indefinite (−1.52, +0.48), Re λ(D) < 0
