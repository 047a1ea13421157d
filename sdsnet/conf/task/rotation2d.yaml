# @package _global_
# What an experiment needs to know about Rotation2D (SPEC §3.7's plant q̇ = A(q) u on the unit
# square): Euler at 5 ms, control every 50 ms (the PDA planner's step), λ = 2, Λ = 10, a two-phase
# reach protocol and, for a learnt model (perturbation=task), a stronger rotation (ρ × 1.25).
defaults:
  - /protocol@task.protocol: rotation2d_reach

sim:
  dt: 0.005
  control_dt: 0.05
  integrator: euler
controller:
  speed_field:
    _target_: sdsnet.control.ProportionalField
    field_gain: 2.0

task:
  gain: 10.0
  region_low: [0.02, 0.02]
  region_high: [0.98, 0.98]
  setpoint_low: [0.2, 0.2]
  setpoint_high: [0.8, 0.8]
  start_low: [0.1, 0.1]
  start_high: [0.9, 0.9]
  babble_u_low: [-1.0, -1.0]
  babble_u_high: [1.0, 1.0]
  episode_s: 5.0
  grid_points: 9
  drift_param: rotation           # perturbation=drift: the rotation amplitude ρ drifts
  perturbation:
    _target_: sdsnet.perturbations.ParameterMismatch
    model_params: {}
    model_scale: {}
    plant_params: {}
    plant_scale: {rotation: 1.25}
