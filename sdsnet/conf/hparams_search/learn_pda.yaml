# @package _global_
# Optuna search over a few PDA-map hyper-parameters on the main job (experiment=learn_bioreactor:
# online learning on the nominal bioreactor, then Fig. 3 on a plant with γ × 1.13):
#   python scripts/train.py hparams_search=learn_pda [hydra.sweeper.n_trials=N] [hydra/launcher=joblib hydra.sweeper.n_jobs=2]
# Each trial is one main-job run (about 15-20 s on 2 cores); the objective is the worst |phase-end
# error| in c1 of the learnt network with SDS feedback (summary.worst_phase_end_abs_error_pct), minimised.
defaults:
  - override /experiment: learn_bioreactor
  - override /hydra/sweeper: optuna

optimized_metric: summary.worst_phase_end_abs_error_pct

output:
  checkpoint: false   # a search keeps its metrics and logs, not a checkpoint per trial

hydra:
  hydra_logging:
    loggers:
      alembic: {level: WARNING}   # optuna's storage module logs its plug-ins at start-up
  mode: MULTIRUN
  sweep:
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}   # categorical draws can repeat: keep the trial number
  sweeper:
    direction: minimize
    study_name: learn_pda
    storage: null
    n_trials: 20
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 8
    params:
      network.units: choice(60, 100, 150, 200)            # GDL nodes
      network.neighbour_weight: interval(0.0, 1.0)        # weight of the GC neighbours' CCs in a node's fit
      network.ng_eps.0: interval(0.1, 0.9)                # neural-gas step ε at the start of annealing
      network.ridge: tag(log, interval(1.0e-8, 1.0e-3))   # relative ridge of the local affine inverse
