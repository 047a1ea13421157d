# The main entry point: python scripts/train.py [experiment=...] [group=option] [key=value]
defaults:
  - _self_          # first, so that experiment files override the values below
  - plant: bioreactor
  - network: analytic
  - controller: sds
  - perturbation: none
  - experiment: learn_bioreactor   # the main job: the PDA map learns online, then Fig. 3 on a γ × 1.13 plant

seed: 0
resume: null      # PATH of a checkpoint.pt: continue an online-learning run
device: cpu        # cpu | cuda | cuda:N
dtype: float64     # float64 | float32
threads: null

sim:
  dt: 0.01                 # integration step (s)
  control_dt: 0.5          # control (zero-order-hold) interval (s), an integer multiple of dt
  integrator: euler        # euler (the paper's) | rk4
  measurement_noise: 0.0   # std of Gaussian noise on the measured state (controller inputs)

output:
  tensorboard: true
  figure: true
  checkpoint: true

hydra:
  run:
    dir: outputs/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
