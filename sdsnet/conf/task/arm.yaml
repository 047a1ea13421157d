# @package _global_
# What an experiment needs to know about the two-link arm (SPEC §2.3): RK4 at 1 ms, control every
# 10 ms, the second-order speed field, Λ = 50 (Λ·Δt_c = 0.5), the grasp protocol and, for a learnt
# model (perturbation=task), the 2 kg payload grasped at 2 s and released at 4 s.
defaults:
  - /protocol@task.protocol: arm_grasp

sim:
  dt: 0.001
  control_dt: 0.01
  integrator: rk4
controller:
  speed_field:
    _target_: sdsnet.control.second_order.SecondOrderField
    field_gain: 4.0                # λ: v_d(q) = λ (q* − q)
    velocity_gain: 10.0            # λ_v: a_d = λ_v (v_d − q̇) + (∂v_d/∂q) q̇

task:
  gain: 50.0
  region_low: [-2.5, -2.0, -4.0, -4.0]      # (q1, q2, q1dot, q2dot)
  region_high: [1.5, 2.0, 4.0, 4.0]
  setpoint_low: [-0.4, -0.6, 0.0, 0.0]
  setpoint_high: [0.8, 0.6, 0.0, 0.0]
  start_low: [-1.8, -0.8, -0.5, -0.5]
  start_high: [0.8, 0.8, 0.5, 0.5]
  babble_u_low: [-25.0, -10.0]     # torques (N m)
  babble_u_high: [25.0, 10.0]
  episode_s: 6.0
  grid_points: 3                   # probe grid per dimension (3⁴ states × 17 velocities)
  drift_param: payload             # perturbation=drift: the payload mass drifts ...
  drift_base: 1.0                  # ... from 1 kg (the nominal payload is 0 kg: a relative drift needs a base)
  perturbation:
    _target_: sdsnet.perturbations.payload.PayloadPerturbation
    mass: 2.0
    grasp_s: 2.0
    release_s: 4.0
