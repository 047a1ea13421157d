# @package _global_
# Theorem 3.1's ultimate bound against measurements (SPEC §0.3): for each case SDS follows a moving
# set-point q*(t) = c + a ⊙ (sin ωt, cos ωt) for 8 gains Λ log-spaced over a decade of Λ·Δt_c far
# below the discrete-time limit (the theorem is continuous-time: Δt_c ≤ 0.05 s, every step where D = I);
# from the recorded run Δ = min λ_min(D + Dᵀ) over the visited states, sup ‖r‖ of the error
# equation's perturbation term, the bound 2 sup ‖r‖/(ΛΔ), and the measured sup ‖q̇ − v(q, t)‖ over
# the last period. Learnt models: experiment.checkpoints.<network>=PATH, else learnt here with the
# main job's protocol and budget (experiment.learn). Run: python scripts/analyze.py experiment=uub
defaults:
  - /schema/experiment@experiment: uub

sim:
  compile: false                     # eager: compiling a control interval with the PDA map's read-out costs more than it saves

experiment:
  name: uub
  points: 8                          # gains per case, log-spaced over lambda_dt
  warm_start: true                   # w(0) = p_true − p on the start state: z(0) = 0, no start transient
  cases:
    linear:                          # LinearPlant, the model's input gains 1/2 and 1/1.25 of the true ones
      plant: linear
      model: factor
      factor: {rotation_deg: 0.0, scale: [2.0, 1.25]}    # D = diag(2, 1.25): D + Dᵀ = diag(4, 2.5), Δ = 2.5
      center: [0.0, 0.0]
      amplitude: [1.0, 1.0]
      omega: 0.1                     # rad/s (period 63 s)
      settle_s: 10.0
      field_gain: 1.0                # λ (the linear task's)
      control_dt: 0.01
      dt: 0.01
      lambda_dt: [0.003, 0.03]       # Λ = 0.3 … 3
    linear_skew:                     # D + Dᵀ indefinite, yet Re λ(D) = 1.25 > 0: stable without the condition
      plant: linear
      model: factor
      factor: {rotation_deg: 60.0, scale: [1.0, 4.0]}    # D = R(60°) diag(1, 4): λ(D + Dᵀ) = −0.5, 5.5
      center: [0.0, 0.0]
      amplitude: [1.0, 1.0]
      omega: 0.1
      settle_s: 10.0
      field_gain: 1.0
      control_dt: 0.01
      dt: 0.01
      lambda_dt: [0.003, 0.03]
    bioreactor:                      # the paper's Fig. 3 mismatch: analytic model with γ̃ = γ/1.13 (D = I)
      plant: bioreactor
      model: analytic
      model_scale: {gamma: 0.8849557522123894}
      center: [0.1512, 0.8333]       # between Fig. 3's two set-points
      amplitude: [0.02, 0.03]
      omega: 0.05                    # rad/s (period 126 s)
      settle_s: 30.0
      field_gain: 0.3                # λ (the paper's)
      control_dt: 0.01               # D = I makes the bound sharp: the sampled loop must be near-continuous (at the
                                     # paper's 0.5 s it exceeds the bound from Λ·Δt_c ≈ 0.19 on, by 59 % at 0.5)
      dt: 0.01
      lambda_dt: [0.002, 0.02]       # Λ = 0.2 … 2
    rbf:                             # the main job's RBF network on a plant whose γ is 13 % above the one it learnt
      plant: bioreactor
      model: rbf
      plant_scale: {gamma: 1.13}
      center: null                   # where the network is most sign-proper on the probe box
      amplitude: [0.02, 0.03]
      omega: 0.05
      settle_s: 30.0
      field_gain: 0.3
      control_dt: 0.05               # D ≠ I: the bound is not sharp, a coarser sampling stays below it
      dt: 0.01
      lambda_dt: [0.01, 0.1]         # Λ = 0.2 … 2
    pda:                             # the main job's PDA map, likewise
      plant: bioreactor
      model: pda
      plant_scale: {gamma: 1.13}
      center: null
      amplitude: [0.01, 0.02]        # smaller: the map is sign-proper on about half of the probe box
      omega: 0.05
      settle_s: 30.0
      field_gain: 0.3
      control_dt: 0.05
      dt: 0.01
      lambda_dt: [0.01, 0.1]
  learn:
    enabled: true                    # false: cases without a checkpoint are skipped (metrics["skipped"])
    train:                           # = experiment=learn_bioreactor's train block (the main job)
      episodes: 12
      batch: 64
      episode_s: ${task.episode_s}
      region_low: ${task.region_low}
      region_high: ${task.region_high}
      setpoint_low: ${task.setpoint_low}
      setpoint_high: ${task.setpoint_high}
      start_low: ${task.start_low}
      start_high: ${task.start_high}
      babble_episodes: 1
      babble_u_low: ${task.babble_u_low}
      babble_u_high: ${task.babble_u_high}
      babble_hold_steps: 4
      exploration_noise: 0.01
      pair_state: start
      eval_every: 4                  # (the main job's; no evaluation runs here)
      checkpoint_every: 4            # (no checkpoint is written here)
      grid_points: ${task.grid_points}
      probe_low: null                # probe box (null: the set-point box); center: null searches it
      probe_high: null
      progress: true
  checkpoints:                       # network -> checkpoint.pt of `python scripts/train.py network=<network>`
    rbf: null
    pda: null
  smoke:
    points: 3
    learn.train.episodes: 2
    learn.train.batch: 4
    learn.train.episode_s: 2.0
    learn.train.grid_points: 3
    learn.train.progress: false
    cases.linear.omega: 10.0
    cases.linear.settle_s: 0.1
    cases.linear_skew.omega: 10.0
    cases.linear_skew.settle_s: 0.1
    cases.bioreactor.omega: 10.0
    cases.bioreactor.settle_s: 0.1
    cases.rbf.omega: 10.0
    cases.rbf.settle_s: 0.1
    cases.pda.omega: 10.0
    cases.pda.settle_s: 0.1
