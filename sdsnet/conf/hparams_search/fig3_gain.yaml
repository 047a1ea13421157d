# @package _global_
# Optuna search over the SDS gains on the Fig. 3 protocol (experiment=fig3):
#   python scripts/train.py hparams_search=fig3_gain [hydra.sweeper.n_trials=N] [hydra/launcher=joblib hydra.sweeper.n_jobs=2]
# Each trial is one fig3 run; the objective is the worst |phase-end error| in c1 over the cases with
# feedback and the network model (metrics.json: summary.worst_phase_end_abs_error_pct), minimised.
# The sweep folder gets optimization_results.yaml (best_params, best_value) and one folder per trial.
defaults:
  - override /experiment: fig3
  - override /hydra/sweeper: optuna

optimized_metric: summary.worst_phase_end_abs_error_pct

hydra:
  hydra_logging:
    loggers:
      alembic: {level: WARNING}   # optuna's storage module logs its plug-ins at start-up
  mode: MULTIRUN      # no -m needed
  sweep:
    # the trial number first: two trials may draw the same values (the folder name must stay unique)
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  sweeper:
    direction: minimize
    study_name: fig3_gain
    storage: null     # e.g. sqlite:///fig3_gain.db to keep the study and resume it
    n_trials: 20
    n_jobs: 1         # trials per batch; with a parallel launcher (hydra/launcher=joblib) set it to the jobs
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 8   # random trials before TPE models the objective
    params:
      # Λ (1/s): the discrete integral action is stable only for Λ·Δt_c < 1, Δt_c = sim.control_dt = 0.5 s
      controller.gain: interval(0.05, 1.95)
      # λ (1/s) of the speed field v(q) = λ (q* − q)
      controller.speed_field.field_gain: interval(0.1, 1.0)
