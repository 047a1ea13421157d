# Time-delay control / INDI (SPEC §4.7): u_k = u_{k−1} + Λ Δt_c (p(q_k, v_k) − p(q_k, q̂̇_k)).
_target_: sdsnet.control.baselines.TimeDelayControl
gain: ${task.gain}
velocity: backward
clip: false
anti_windup: false
