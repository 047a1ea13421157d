# @package _global_
# Control through the PDA map itself (issue 9, SPEC §3.4–3.5 with SDS): the map learnt online on the
# bioreactor exactly as in the main job (experiment=learn_bioreactor: the same train block, so the
# same map for the same seed) drives the plant between start/target pairs with nothing else — the
# diffusion field from the start node (source) to the target node (sink), computed once per plan,
# gives the direction, the control connections of the active interneurons the action, and SDS a
# second copy of the map for w. A forbidden box of state space is signalled after learning by
# inhibiting the GCs that meet it (no retraining). Compared with the main job's controller (SDS,
# v = λ (q* − q), same map), which knows nothing of the region. The true plant is the nominal one.
defaults:
  - /schema/experiment@experiment: pda_bioreactor
  - override /network: pda
  - override /perturbation: task   # only for perturbed: true (γ × 1.13)

experiment:
  name: pda_bioreactor
  train:                             # = experiment=learn_bioreactor's train block (tests/test_pda_bioreactor.py checks it)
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
    eval_every: 4                    # (the main job's; here no evaluation runs while learning)
    checkpoint_every: 4              # (the main job's; here the checkpoint is written once, at the end)
    grid_points: ${task.grid_points}
    probe_low: null
    probe_high: null
    progress: true
  # planning episodes
  pairs: 50                          # start/target pairs, drawn with the seed's "pairs" stream
  pair_low: ${task.setpoint_low}     # drawn uniformly in the set-point box
  pair_high: ${task.setpoint_high}
  region: [0.135, 0.165, 0.80, 0.86] # forbidden box [c1_lo, c1_hi, c2_lo, c2_hi] (q units), mid set-point box
  margin: 0.01                       # starts and targets keep this distance from the region (q units, each axis)
  min_distance: 0.03                 # start–target distance at least this (q units)
  inhibit_margin: 0.005              # GCs meeting the region grown by this are inhibited (q units; half the margin)
  time_limit_s: 150.0                # per pair
  reach_pct: 2.0                     # reached: |q − q*| / q* below this (%) in c1 and c2
  field_gain: 1.0                    # λ (1/s) of the planner's velocity λ Σ e_ij (w_j − w_i) / Σ e_ij; null: controller.speed_field.field_gain
  readout: action                    # headline mode: action (Σ e_ij W_ij / Σ e_ij, SPEC §3.5) | velocity (p(q, v_plan)); both run
  perturbed: false                   # true: also on the perturbation's plant (perturbation=task: γ × 1.13)
  trajectories: 12                   # per controller in the figure (pairs crossing the region first)
