# The analyses: python scripts/analyze.py experiment=sp_arm|gain_study|noise [checkpoint=PATH] [key=value]
# sp_arm: sign-properness (D + Dᵀ, Euclidean and model-inertia metric); gain_study: error vs Λ and
# the invertive case; noise: input vs integrator noise. checkpoint (sp_arm): analyse that network
# (read with the checkpoint API and rebuilt through sdsnet's registry). The analyses are experiments
# like any other (sdsnet.experiments.sp_arm.SpArm, gain_study.GainStudy, noise_study.NoiseStudy).
defaults:
  - train
  - override experiment: sp_arm
  - _self_

checkpoint: null

hydra:
  run:
    dir: outputs/analyze/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
