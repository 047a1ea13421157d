# Locally weighted projection regression (Vijayakumar, D'Souza & Schaal 2005; SPEC §4.6): Gaussian
# receptive fields added on demand, each with an incremental PLS regression.
# n, m and the region (region_low / region_high) are passed at runtime by the experiment.
_target_: sdsnet.models.lwpr.LWPRInverse
input: affine          # affine: fields over q, local PLS on [q, q̇, (q − c)⊗q̇] (u = P(q) q̇ + s(q)) | generic: over (q, q̇)
seed: ${seed}          # network.generator (from the run's top-level seed; LWPR draws nothing)
qdot_scale: ${oc.select:task.qdot_scale,0.05}  # 0.05, or the plant task's task.qdot_scale (one per state)
                       # q̇ normalisation; the generic input covers only ±qdot_scale (pairs beyond are not learnt):
                       # raise it to the data's q̇ range for input=generic (about 0.2 in learn_bioreactor)
max_units: 100         # receptive-field slots (preallocated); no field is created once all are in use
init_D: 100.0          # initial metric D = init_D·I in normalised coordinates (width 1/sqrt(init_D) = 0.1)
w_gen: 0.1             # create a field at x when max_k w_k(x) < w_gen
w_prune: 0.9           # prune the narrower of two fields that both weigh a pair above w_prune
w_cutoff: 1.0e-3       # weights below this count 0 in the update (keeps the update local)
init_lambda: 0.99      # forgetting λ per learn call, annealed init_lambda -> final_lambda:
final_lambda: 0.9999   #   λ <- tau_lambda·λ + (1 − tau_lambda)·final_lambda
tau_lambda: 0.99
init_S2: 1.0e-10       # initial SS_r of every projection (regularises β_r = SR_r/SS_r)
add_threshold: 0.9     # add a projection when mse_R < add_threshold·mse_{R−1}
local: bilinear        # affine input: bilinear (P_k linear in q per field) | linear (P_k constant)
init_proj: 2           # projections a new field starts with
max_proj: null         # at most this many (null: the regression input's dimension)
update_D: true         # adapt the distance metric (gradient of log weighted CV error + penalty Σ D_ij²)
diag_only: true        # diagonal M only (one width per input dimension); false: upper-triangular M
init_alpha: 0.1        # metric learning rate (no meta-learning)
penalty: 1.0e-6        # the penalty weight γ on Σ D_ij²
metric_rule: batch     # batch: J = the batch's mean CV error (one pair: only the penalty moves D) | running: the
                       #   field's running E/W with the reference library's step safeguards (sdsnet.lwprbench)
update: batch          # batch: a learn call's pairs as one step (the above) | sequential: each pair in turn by the
                       #   reference algorithm (per-projection forgetting, PRESS gradient; in C on the CPU, torch
                       #   elsewhere; metric_rule stays batch); its hyper-parameters mean the reference library's
                       #   mapped to the normalised input (docs/benchmarks.md, LWPR against its reference library)
