# Rotation2D (SPEC §3.7's plant, no walls): reach two set-points of the unit square, 5 s each.
q0: [0.2, 0.2]
setpoints: [[0.75, 0.7], [0.3, 0.65]]
phase_s: 5.0
settle_threshold_pct: 2.0
