# LinearPlant set-point steps: two phases of 10 s from (1, -1).
q0: [1.0, -1.0]
setpoints: [[0.5, 0.5], [-0.5, 1.0]]
phase_s: 10.0
settle_threshold_pct: 2.0
