# @package _global_
# Learning under SDS vs static control (SPEC §2.6, issue 10 claim 1): every network of
# experiment.networks learns online, for every seed of experiment.seeds, twice — the pairs produced
# by the run's SDS controller (the main job, experiment=learn_bioreactor) and by the static controller
# (controller=static) — with the same budget, boxes and random streams; curves of the tracking error
# during learning, the network error and λ_min(D + Dᵀ) on the probe, then each learnt network in the
# main job's evaluation with SDS. A cell is what `python scripts/train.py network=X seed=S
# [controller=static]` learns. Run: python scripts/train.py experiment=learn_compare threads=1
defaults:
  - learn_bioreactor
  - override /schema/experiment@experiment: learn_compare

experiment:
  name: learn_compare
  networks: [pda, rbf, cmac, llm, mlp, lwpr]   # options of conf/network/ (learned ones)
  seeds: [0, 1, 2, 3, 4]                       # each cell's top-level seed (network and learning streams)
  train:
    eval_every: 0          # no periodic evaluations or checkpoints in the cells (they change nothing learnt)
    checkpoint_every: 0
