# Level steps of the two tanks: two phases of 30 s from (0.5, 0.5) m.
q0: [0.5, 0.5]
setpoints: [[0.8, 0.5], [0.3, 0.6]]
phase_s: 30.0
settle_threshold_pct: 2.0
