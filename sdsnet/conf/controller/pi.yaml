# PI on the integrated speed-field error in control coordinates, SDS's linear equivalent (SPEC §4.7):
# w = Λ (p(q, ξ) − p(q, 0)),  ξ += Δt_c v(q) − Δq. Same Λ and speed field as SDS.
_target_: sdsnet.control.baselines.PIController
gain: ${task.gain}
velocity: backward
clip: false
anti_windup: false
