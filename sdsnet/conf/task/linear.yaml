# @package _global_
# What an experiment needs to know about LinearPlant: control every 0.1 s, λ = 1, Λ = 5, the
# set-point-step protocol and, for a learnt model (perturbation=task), an input gain halved
# (D = I/2, sign-proper).
defaults:
  - /protocol@task.protocol: linear_step

sim:
  dt: 0.01
  control_dt: 0.1
  integrator: euler
controller:
  speed_field:
    _target_: sdsnet.control.ProportionalField
    field_gain: 1.0

task:
  gain: 5.0
  region_low: [-2.0, -2.0]
  region_high: [2.0, 2.0]
  setpoint_low: [-1.0, -1.0]
  setpoint_high: [1.0, 1.0]
  start_low: [-1.5, -1.5]
  start_high: [1.5, 1.5]
  babble_u_low: [-3.0, -3.0]
  babble_u_high: [3.0, 3.0]
  episode_s: 10.0
  grid_points: 9
  drift_param: A                   # perturbation=drift: the input matrix drifts (elementwise)
  perturbation:
    _target_: sdsnet.perturbations.ParameterMismatch
    model_params: {}
    model_scale: {}
    plant_params: {}
    plant_scale: {A: 0.5}
