# Two-input chaotic bioreactor, SPEC §1.2. u_low: [0, 0] enforces physical flows u, v >= 0.
_target_: sdsnet.plants.Bioreactor
params:
  beta: 0.02
  gamma: 0.48
  S: 1.0
u_low: null
u_high: null
