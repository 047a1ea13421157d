# @package _global_
# What an experiment needs to know about the tanks: control every 0.5 s, λ = 0.5 (a 2 s time constant),
# Λ = 1 (Λ·Δt_c = 0.5), the level-step protocol and, for a learnt model (perturbation=task), both pumps
# worn to 70 % of what they are commanded (D = 0.7 I: sign-proper).
defaults:
  - /protocol@task.protocol: tanks_levels

sim:
  dt: 0.05
  control_dt: 0.5
  integrator: rk4
controller:
  speed_field:
    _target_: sdsnet.control.ProportionalField
    field_gain: 0.5

task:
  gain: 1.0
  region_low: [0.05, 0.05]
  region_high: [1.5, 1.5]
  setpoint_low: [0.2, 0.2]
  setpoint_high: [1.2, 1.2]
  start_low: [0.2, 0.2]
  start_high: [1.2, 1.2]
  babble_u_low: [0.0, 0.0]
  babble_u_high: [1.2, 1.2]
  episode_s: 20.0
  grid_points: 9
  drift_param: k1                  # perturbation=drift: pump 1 wears slowly
  perturbation:
    _target_: sdsnet.perturbations.ParameterMismatch
    model_params: {}
    model_scale: {}
    plant_params: {}
    plant_scale: {k1: 0.7, k2: 0.7}
