# @package _global_
# Noise as the seed paper's discussion states it (SPEC §0.4) on the two-link arm (SDS Λ = 50,
# Δt_c = 0.01 s, exact model, no payload; hanging → (0, 0) → (0.6, 0) rad at 3 s, 6 s episode):
# bounded uniform noise of amplitude a at the controller inputs (rad and rad/s on the measured
# state) vs noise where w is integrated, of the same peak effect on ẇ (2 Λ ‖M̂‖ a / Δt_c N·m/s).
# Run: python scripts/analyze.py experiment=noise
defaults:
  - override /network: analytic   # the arm's analytic inverse (a learned arm network needs a region)
  - override /plant: arm

controller:
  gain: 50.0
  speed_field:
    _target_: sdsnet.control.second_order.SecondOrderField
    field_gain: 4.0
    velocity_gain: 10.0

sim:
  dt: 0.001
  control_dt: 0.01
  integrator: rk4

experiment:
  name: noise
  runner: sdsnet.run.analysis.run_noise
  noise:
    gain: 50.0                                # Λ
    amplitudes: [0.001, 0.01, 0.1, 0.3, 1.0]  # a (rad, rad/s); SPEC §2.3 quotes a = 1e-3
    hold_steps: 1                             # a new draw every control instant
  q0: [-1.5707963267948966, 0.0, 0.0, 0.0]
  setpoints: [[0.0, 0.0, 0.0, 0.0], [0.6, 0.0, 0.0, 0.0]]
  phase_s: 3.0
  settle_threshold_pct: 2.0
  cases:
    exact: {model: exact}
