# The seed paper's Fig. 3 protocol (SPEC §1.6): start (c1, c2), a stable focus for 50 s, then a
# set-point in the domain of attraction of a limit cycle for 50 s.
q0: [0.0737, 0.8760]                              # start state (c1, c2)
setpoints: [[0.1287, 0.8688], [0.1737, 0.7978]]   # one set-point per phase
phase_s: 50.0                                     # seconds per phase
settle_threshold_pct: 2.0                         # settle time: |e| stays below this (%)
