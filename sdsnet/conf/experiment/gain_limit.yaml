# @package _global_
# The discrete-time gain limit of SDS (SPEC §1.6, §2.2): Λ·Δt_c below ~1 is stable, Λ = 4
# (Λ·Δt_c = 2) diverges. Approximate model γ̃ = γ/1.13, no clipping, the Fig. 3 protocol.
defaults:
  - override /network: analytic
  - override /perturbation: mismatch

perturbation:
  model_scale:
    gamma: 0.8849557522123894   # 1/1.13

experiment:
  name: gain_limit
  q0: [0.0737, 0.8760]
  setpoints: [[0.1287, 0.8688], [0.1737, 0.7978]]
  phase_s: 50.0
  settle_threshold_pct: 2.0
  cases:   # the gain key overrides controller.gain for that episode
    gain_0.25: {model: network, feedback: true, perturbed: true, gain: 0.25}
    gain_1: {model: network, feedback: true, perturbed: true, gain: 1.0}
    gain_2.5: {model: network, feedback: true, perturbed: true, gain: 2.5}
    gain_3: {model: network, feedback: true, perturbed: true, gain: 3.0}
    gain_4: {model: network, feedback: true, perturbed: true, gain: 4.0}
