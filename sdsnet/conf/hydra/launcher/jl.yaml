# @package _global_
defaults:
  - /hydra/launcher/joblib@hydra.launcher
threads: 1
hydra:
  launcher:
    n_jobs: 2
