# q̇ = B q + A u, the test plant with closed-form answers.
_target_: sdsnet.plants.LinearPlant
params:
  B: [[-1.0, 1.0], [0.0, -2.0]]
  A: [[1.0, 0.0], [0.0, 1.0]]
u_low: null
u_high: null
domain_radius: 1.0e6
