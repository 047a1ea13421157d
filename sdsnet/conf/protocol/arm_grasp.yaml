# The arm's protocol (SPEC §2.3): hanging down at rest, lifted to the stretched horizontal pose
# (0, 0), raised to (0.6, 0) rad at 3 s; the episode ends at 6 s. States (q1, q2, q1dot, q2dot).
q0: [-1.5707963267948966, 0.0, 0.0, 0.0]
setpoints: [[0.0, 0.0, 0.0, 0.0], [0.6, 0.0, 0.0, 0.0]]
phase_s: 3.0
settle_threshold_pct: 2.0          # settle time: max joint error below 0.02 rad (error in % of 1 rad)
