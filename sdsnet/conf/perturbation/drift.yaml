# A parameter of the true plant that drifts during the episode, unknown to the model (SPEC §0.4:
# slow, non-stationary perturbations). With τ = max(t − start_s, 0) s:
#   shape linear: p(t) = p0 (1 + rate · τ)                        rate: relative change per second
#   shape sine:   p(t) = p0 (1 + amplitude · sin(2π τ / period_s))
# in the episodes marked perturbed. shape, rate, amplitude, period_s and start_s may each be one value
# per episode. param: the plant parameter (null: the task's task.drift_param if it names one, else γ on
# the bioreactor, the payload on the arm); base: p0 (null: the true plant's own value; the arm's payload
# is 0 kg, so it needs one, e.g. perturbation.base=1.0).
_target_: sdsnet.perturbations.DriftPerturbation
param: ${oc.select:task.drift_param,null}
shape: linear
rate: 0.002          # 0.2 %/s: γ 20 % above nominal after the 100 s Fig. 3 protocol
amplitude: 0.05      # ±5 %
period_s: 40.0
start_s: 0.0
base: ${oc.select:task.drift_base,null}
model_params: {}     # what the model believes (absolute values; default: the nominal plant) ...
model_scale: {}      # ... or factors on the nominal value, e.g. {gamma: 0.885} (experiment=fig3)
