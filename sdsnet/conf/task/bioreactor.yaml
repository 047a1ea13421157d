# @package _global_
# What an experiment needs to know about the bioreactor (chosen with plant=bioreactor: train.yaml
# composes task=${plant}): the paper's integration and control steps, the speed field, the boxes
# online learning draws from, its evaluation protocol (Fig. 3) and the perturbation a learnt model
# is evaluated under (perturbation=task): the true γ 13 % above the one it learnt on.
defaults:
  - /protocol@task.protocol: fig3

sim:
  dt: 0.01
  control_dt: 0.5
  integrator: euler
controller:
  speed_field:
    _target_: sdsnet.control.ProportionalField
    field_gain: 0.3                # λ (1/s) in v(q) = λ (q* − q)

task:
  gain: 1.0                        # Λ (1/s) of the SDS-type controllers (Λ·Δt_c = 0.5)
  region_low: [0.05, 0.55]         # operating region a learnt network covers (c1, c2)
  region_high: [0.35, 0.95]
  setpoint_low: [0.10, 0.76]       # online learning draws set-points from this box ...
  setpoint_high: [0.20, 0.90]
  start_low: [0.07, 0.70]          # ... and start states from this one
  start_high: [0.25, 0.92]
  babble_u_low: [0.3, 0.0]         # motor babbling: random held flows (u, v) in this box
  babble_u_high: [1.3, 0.3]
  episode_s: 50.0                  # one learning episode
  grid_points: 9                   # probe grid per dimension (network error, λ_min(D + Dᵀ))
  drift_param: gamma              # perturbation=drift: the parameter that drifts by default
  perturbation:                    # perturbation=task: the plant of the evaluation is off by γ × 1.13
    _target_: sdsnet.perturbations.ParameterMismatch
    model_params: {}
    model_scale: {}
    plant_params: {}
    plant_scale: {gamma: 1.13}
