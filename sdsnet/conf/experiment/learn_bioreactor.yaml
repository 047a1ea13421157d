# @package _global_
# Learning while controlling (SPEC §2.6): the network learns the bioreactor's inverse dynamics
# online from SDS-controlled action–response pairs on the nominal plant, then runs the Fig. 3
# protocol on a plant whose γ is 13 % above the one it learnt on, with and without SDS feedback.
defaults:
  - override /network: pda
  - override /perturbation: mismatch

perturbation:
  plant_scale:
    gamma: 1.13

experiment:
  name: learn_bioreactor
  runner: sdsnet.run.online.run
  train:
    episodes: 12
    batch: 64                        # plants learning in parallel
    episode_s: 50.0
    region_low: [0.05, 0.55]         # operating region the network covers (c1, c2)
    region_high: [0.35, 0.95]
    setpoint_low: [0.10, 0.76]       # set-points drawn uniformly from this box
    setpoint_high: [0.20, 0.90]
    start_low: [0.07, 0.70]          # start states drawn uniformly from this box
    start_high: [0.25, 0.92]
    babble_episodes: 1               # motor babbling with random held actions first
    babble_u_low: [0.3, 0.0]
    babble_u_high: [1.3, 0.3]
    babble_hold_steps: 4
    exploration_noise: 0.01          # std of Gaussian noise added to the SDS action
    pair_state: start                # the pair's state: start | midpoint | end of the interval
    eval_every: 4                    # Fig. 3 evaluation every N episodes (0: only at the end)
    checkpoint_every: 4
    grid_points: 9                   # probe grid per dimension for the network error and λ_min(D + Dᵀ)
    probe_low: null                  # probe box (null: the set-point box, where the network controls)
    probe_high: null
    progress: true
  # evaluation: the Fig. 3 protocol with the learned network
  q0: [0.0737, 0.8760]
  setpoints: [[0.1287, 0.8688], [0.1737, 0.7978]]
  phase_s: 50.0
  settle_threshold_pct: 2.0
  cases:
    learned_feedback: {model: network, feedback: true, perturbed: true}
    learned_no_feedback: {model: network, feedback: false, perturbed: true}
    exact_feedback: {model: exact, feedback: true, perturbed: true}
