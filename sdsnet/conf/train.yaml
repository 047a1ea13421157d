# The main entry point: python scripts/train.py [experiment=...] [group=option] [key=value]
defaults:
  - _self_          # first, so that experiment files override the values below
  - plant: bioreactor
  - network: analytic
  - controller: sds
  - perturbation: none
  - task: ${plant}  # what experiments need to know about the plant: steps, speed field, Λ, boxes, protocol
  - experiment: learn_bioreactor   # the main job: the PDA map learns online, then Fig. 3 on a γ × 1.13 plant
  - debug: null                    # debug=smoke: tiny budgets (experiment.smoke) for tests
  - variant: null                  # variant=beta_up|s_down|setpoints_a|setpoints_b: the main job on another plant or protocol
  - hparams_search: null           # hparams_search=fig3_gain|learn_pda: an Optuna search (a multirun)

seed: 0          # every random stream of the run derives from it (an integer >= 0)
smoke: false     # true (debug=smoke): apply experiment.smoke, the experiment's tiny budget
resume: null      # PATH of a checkpoint.pt: continue an online-learning run
device: cpu        # cpu | cuda | cuda:N
dtype: float64     # float64 | float32
threads: null      # torch.set_num_threads(N) in each job before it works; null: torch's default. Set it when
                   # parallel jobs share a machine (hydra/launcher=submitit_local: threads=1)
optimized_metric: null   # dotted path into metrics.json that the job returns for a sweeper to minimise,
                         # e.g. summary.worst_phase_end_abs_error_pct (set by hparams_search=...)

sim:
  dt: 0.01                 # integration step (s)
  control_dt: 0.5          # control (zero-order-hold) interval (s), an integer multiple of dt
  integrator: euler        # euler (the paper's) | rk4
  measurement_noise: 0.0   # std of Gaussian noise on the measured state (controller inputs)
  compile: auto            # auto | true | false | aot: run each control interval as one torch.compile-d kernel
                           # (auto: where the rollout is long enough to pay for the compile; same numbers);
                           # aot: built ahead of time by AOTInductor (~15 us an interval at N = 1 against ~90; the
                           # build, ~20 s, is kept in ~/.cache/sdsnet/aot; online learning runs it as true)

output:
  tensorboard: true
  figure: true
  checkpoint: true

hydra:
  run:
    dir: outputs/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}   # one folder per job named by its overrides: seed=1,controller.gain=0.5
  job:
    name: ${hydra.job.config_name}   # train.log / evaluate.log in the run folder, the job name a scheduler shows
    chdir: false
    config:
      override_dirname:
        # left out of the folder names: the search's name, and switches that do not change the results
        exclude_keys: [hparams_search, output.tensorboard, output.figure, output.checkpoint, threads, experiment.train.progress, sim.compile]
