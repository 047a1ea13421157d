# python scripts/export.py checkpoint=PATH [out=FILE.pt2] [device=cpu|cuda]
# The checkpoint's SDS controller, learnt network inside, as one torch.export program
# (q, q_star, w, q_prev) -> (u, w_new); checked against the rollout before it is written (sdsnet/run/export.py).
checkpoint: ???
out: null            # the .pt2 to write; null: <run dir>/controller.pt2
device: cpu          # where the program runs (the tensors inside it live there)
threads: null
check:
  episodes: 64       # closed-loop episodes of the saved nominal plant the program must reproduce
  seconds: 20.0      # their length (a multiple of the saved sim.control_dt)
  seed: 0            # draws the starts and set-points from the run's boxes
  tol: null          # max |u_program - u_rollout|; null: 1e-12 in float64, 1e-5 in float32

hydra:
  run:
    dir: outputs/export/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/export/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: ${hydra.job.config_name}
    chdir: false
