# First-order input-space disturbance observer (SPEC §4.7) with bandwidth L = gain (1/s):
# d̂ += (1 − e^{−L Δt_c}) (p(q_prev, q̂̇) − u_prev − d̂),  u = p(q, v(q)) − d̂.
_target_: sdsnet.control.baselines.DisturbanceObserver
gain: ${task.gain}
velocity: backward
clip: false
anti_windup: false
