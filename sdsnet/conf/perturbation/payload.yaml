# A point payload grasped and released during the episode, unknown to the model (plant=arm).
# mass is added to the true plant's payload from grasp_s to release_s (s from the episode start)
# in the episodes marked perturbed; each may be one value per episode.
_target_: sdsnet.perturbations.payload.PayloadPerturbation
mass: 2.0
grasp_s: 2.0
release_s: 4.0
