# python scripts/evaluate.py checkpoint=PATH [experiment=...] [perturbation=...] [key=value]
# The network (with its learned or model tensors) and the controller come from the checkpoint;
# the plant, the experiment and the perturbation come from this config.
defaults:
  - train
  - _self_

checkpoint: ???

hydra:
  run:
    dir: outputs/evaluate/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
