# SDS control, SPEC §2.2: u = p(q, v(q)) + w,  w += Δt_c Λ (p(q, v(q)) − p(q, q̂̇)).
# control_dt and the actuator box are passed at runtime (sim.control_dt, plant.u_low/u_high).
_target_: sdsnet.control.SDSController
gain: 1.0              # Λ (1/s); Λ·Δt_c must stay below ~1
velocity: backward     # backward (difference over the control interval) | exact
clip: false            # clamp u into the plant's actuator box
anti_windup: false     # conditional integration while saturated (needs clip)
speed_field:
  _target_: sdsnet.control.ProportionalField
  field_gain: 0.3      # λ (1/s) in v(q) = λ (q* − q)
