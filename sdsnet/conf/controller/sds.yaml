# SDS control, SPEC §2.2: u = p(q, v(q)) + w,  w += Δt_c Λ (p(q, v(q)) − p(q, q̂̇)).
# control_dt and the actuator box are passed at runtime (sim.control_dt, plant.u_low/u_high); the
# speed field v(q) (controller.speed_field) and the default Λ come with the plant (conf/task/<plant>.yaml).
_target_: sdsnet.control.SDSController
gain: ${task.gain}     # Λ (1/s); Λ·Δt_c must stay below ~1
velocity: backward     # backward (difference over the control interval) | exact
clip: false            # clamp u into the plant's actuator box
anti_windup: false     # conditional integration while saturated (needs clip)
