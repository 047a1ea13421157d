# The model is the plant.
_target_: sdsnet.perturbations.NoPerturbation
