# @package _global_
# SPEC §2.3 demo: a two-link arm (uniform 1 kg, 1 m links, vertical plane) holds its stretched
# horizontal pose (0, 0), grasps a 2 kg tip payload at t = 2 s that the model never knows, is sent
# to (0.6, 0) rad at t = 3 s and releases the object at t = 4 s; the episode ends at 6 s.
# Start pose, targets and episode length are not given in SPEC: this choice reproduces its table
# (static 0.96 rad, SDS Λ = 50 0.23 rad, Λ = 100 0.11 rad, Λ = 200 diverged). It starts hanging
# down and lifts to (0, 0) in the first 2 s (transient over before the grasp).
# Deviation = max over joints of |q − q_exact| at the control instants, q_exact = the same controller
# with a model that knows the payload at every instant (a reference twin in the same batch).
defaults:
  - override /network: analytic   # the arm's analytic inverse (a learned arm network needs a region)
  - override /plant: arm
  - override /perturbation: payload   # the events of the true plant, unknown to the model

perturbation:
  mass: 2.0                       # kg, added to the tip (one value per case allowed)
  grasp_s: 2.0                    # s from the episode start
  release_s: 4.0                  # s; null = held to the end

controller:
  gain: 50.0                      # Λ (1/s) for cases without their own gain
  speed_field:
    _target_: sdsnet.control.second_order.SecondOrderField
    field_gain: 4.0               # λ: v_d(q) = λ (q* − q)
    velocity_gain: 10.0           # λ_v: a_d = λ_v (v_d − q̇) + (∂v_d/∂q) q̇

sim:
  dt: 0.001                       # RK4 step (s)
  control_dt: 0.01                # control interval (s): Λ·Δt_c = 2 at Λ = 200
  integrator: rk4

experiment:
  name: arm_grasp
  runner: sdsnet.run.arm_grasp.run
  q0: [-1.5707963267948966, 0.0, 0.0, 0.0]      # hanging down, at rest
  setpoints: [[0.0, 0.0, 0.0, 0.0], [0.6, 0.0, 0.0, 0.0]]   # (q*, 0): stretched horizontal, then raised
  tip_targets: null               # or [[x, y], ...] tip positions (m) per phase, solved by inverse kinematics
  elbow: down                     # inverse-kinematics branch for tip_targets: down (q2 < 0) | up
  phase_s: 3.0                    # target switch at 3 s, episode 6 s
  settle_threshold_pct: 2.0       # settle time: max joint error below 0.02 rad (error in % of 1 rad)
  cases:                          # each also runs as its exact-model reference twin in the same batch
    static: {model: network, feedback: false}
    sds_gain_25: {model: network, gain: 25.0}
    sds_gain_50: {model: network, gain: 50.0}
    sds_gain_100: {model: network, gain: 100.0}
    sds_gain_200: {model: network, gain: 200.0}
