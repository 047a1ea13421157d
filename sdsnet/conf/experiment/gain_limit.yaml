# @package _global_
# The discrete-time gain limit of SDS (SPEC §1.6, §2.2): Λ·Δt_c below ~1 is stable, Λ = 4
# (Λ·Δt_c = 2) diverges. Approximate model γ̃ = γ/1.13, no clipping, the Fig. 3 protocol.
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
  name: gain_limit
  cases:   # the gain key overrides controller.gain for that episode
    gain_0.25: {model: network, feedback: true, perturbed: true, gain: 0.25}
    gain_1: {model: network, feedback: true, perturbed: true, gain: 1.0}
    gain_2.5: {model: network, feedback: true, perturbed: true, gain: 2.5}
    gain_3: {model: network, feedback: true, perturbed: true, gain: 3.0}
    gain_4: {model: network, feedback: true, perturbed: true, gain: 4.0}
