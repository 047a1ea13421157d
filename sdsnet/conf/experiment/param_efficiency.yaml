# @package _global_
# Tracking error vs the number of units, with SDS and with the static controller alone (issue 10,
# claim 2: SDS "relaxes the number of parameters required to achieve a given precision"). Every
# network of `sweep` learns online at every size for every seed (the main job's learning, seeded as
# `train.py network=<network> seed=<seed>`), with a data budget of `pairs_per_unit` pairs per unit
# (at least train.episodes episodes), then follows a moving reference through the set-point box with
# SDS and without it, on the γ × 1.13 plant (perturbation=task) and on the nominal one. The score is
# the RMS error over c1 and c2 after settle_s (and the RMS of q̇ − v(q)); units_ratio compares the
# units each controller needs to reach the precisions below. About 25 min with threads=1 on the
# loaded 2-core development machine: python scripts/train.py experiment=param_efficiency threads=1
defaults:
  - learn_bioreactor
  - override /schema/experiment@experiment: param_efficiency

experiment:
  name: param_efficiency
  seeds: [0, 1, 2, 3, 4]
  networks: null                   # the entries of sweep to run (null: all of them), e.g. experiment.networks=[rbf,pda]
  pairs_per_unit: 400              # learning pairs per unit (a size learns max(floor, ⌈400 · units / 6400⌉) episodes)
  precision_pct: [1.0, 0.5, 0.3]   # RMS tracking error (%) whose unit counts are compared, unless a network has its own
  train:
    episodes: 2                    # the budget's floor: babbling + one SDS episode (2 × 64 plants × 100 steps)
    eval_every: 0
    checkpoint_every: 0
  reference:                       # r(t) = centre + amplitude ⊙ sin(2π t / period_s + phase)
    centre: null                   # null: the middle of the set-point box (0.15, 0.83)
    amplitude: [0.04, 0.05]        # inside the set-point box [0.10, 0.20] × [0.76, 0.90]
    phase_deg: [0.0, 90.0]         # an ellipse
    period_s: 200.0
    periods: 1.0                   # scored periods
    settle_s: 50.0                 # not scored: the start transient (w starts at 0)
    feedforward: true              # the controller's set-point r + ṙ/λ: v(q) = ṙ + λ (r − q)
  # network -> the config key that sets its size and its values (units: what num_units() counts), and
  # the precisions: where SDS's error on the γ × 1.13 plant crosses inside the sweep in all 5 seeds
  # (read from a first 5-seed run of this sweep)
  sweep:
    rbf: {key: units, values: [1, 4, 16, 64, 144], precision_pct: [3.0, 1.0, 0.3]}
    cmac:                          # units: cells of the 16 tilings, (resolution + 1)² each; a pair updates 16 cells,
      key: resolution              # so 25 pairs per cell give each cell 400 updates, as 400 pairs per unit elsewhere
      values: [1, 2, 4, 8, 16]
      pairs_per_unit: 25
      precision_pct: [2.0, 1.5, 1.0]
    llm: {key: units, values: [1, 4, 16, 64, 256], anneal_key: t_max, precision_pct: [1.5, 1.2, 1.0]}
    pda: {key: units, values: [2, 6, 16, 50, 200], precision_pct: [0.45, 0.35, 0.3]}
    lwpr:                          # receptive fields made on demand: their number set by the initial metric init_D
      key: init_D                  # (width 1/√init_D; 4 → 1-2 fields, 25 → ~7, 100 → ~17, 400 → ~57); the cap
      values: [4.0, 25.0, 100.0, 400.0]   # max_units is never reached
      overrides: {max_units: 1000}
      precision_pct: [5.0, 3.0, 2.5]      # none is crossed in every seed: the error is not a function of the fields
  # q0, setpoints, phase_s (learn_bioreactor's: Fig. 3) are not what is scored: each job follows the reference,
  # one set-point per control instant
  cases:                           # the learnt network on the γ × 1.13 plant and on the nominal one; the exact floors
    learned_feedback: {model: network, feedback: true, perturbed: true}
    learned_no_feedback: {model: network, feedback: false, perturbed: true}
    nominal_feedback: {model: network, feedback: true, perturbed: false}
    nominal_no_feedback: {model: network, feedback: false, perturbed: false}
    exact_feedback: {model: exact, feedback: true, perturbed: true}
    exact_no_feedback: {model: exact, feedback: false, perturbed: true}
  smoke:
    seeds: [0, 1]
    pairs_per_unit: 20.0
    train.episodes: 1
    train.batch: 4
    train.episode_s: 5.0
    train.grid_points: 3
    train.progress: false
    reference.amplitude: [0.02, 0.03]
    reference.period_s: 12.0
    reference.settle_s: 1.0
    networks: [rbf, lwpr]          # a fixed size and fields made on demand
    sweep.rbf.values: [1, 4]
    sweep.lwpr.values: [4.0, 9.0]
