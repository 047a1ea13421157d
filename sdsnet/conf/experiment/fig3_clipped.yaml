# @package _global_
# Seed paper Fig. 3, paper-faithful reading (SPEC §1.6/§1.7): physical flows u, v >= 0 (clipped
# after adding w), approximate model γ̃ = 1.13 γ.
defaults:
  - fig3
  - override /perturbation: mismatch

plant:
  u_low: [0.0, 0.0]
controller:
  clip: true
perturbation:
  model_scale:
    gamma: 1.13

experiment:
  name: fig3_clipped
