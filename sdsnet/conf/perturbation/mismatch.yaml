# Model/plant parameter mismatch. *_params: absolute values; *_scale: factors on the nominal value.
# model_* change what the analytic model believes; plant_* change the true plant of the episodes
# marked perturbed: true in the experiment's cases.
_target_: sdsnet.perturbations.ParameterMismatch
model_params: {}
model_scale: {}
plant_params: {}
plant_scale: {}
