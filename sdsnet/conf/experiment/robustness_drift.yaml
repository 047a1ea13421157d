# @package _global_
# Robustness to slow perturbations (SPEC §0.4): the Fig. 3 protocol (100 s) on a plant whose γ drifts
# during the episode, unknown to the model — linearly at 0, ±0.1, ±0.2, ±0.4 %/s (γ ends at 0.6–1.4 ×
# nominal) and as one sinusoid (±5 %, period 40 s: at its crest at the end of phase 1) — with and
# without SDS feedback, in one batched rollout (one episode per case). Run it on a learned network with
# `python scripts/evaluate.py checkpoint=PATH experiment=robustness_drift`, or on the analytic nominal
# model with `python scripts/train.py experiment=robustness_drift`.
# Case names: rate_p0.1 = γ rising 0.1 %/s, rate_m0.1 = falling; the drift of each case is the entry
# at the same position in perturbation.shape / rate / amplitude (keep them in the cases' order).
defaults:
  - /schema/experiment@experiment: tracking
  - /protocol@experiment: fig3
  - override /plant: bioreactor
  - override /perturbation: drift

perturbation:
  param: gamma
  shape: [linear, linear, linear, linear, linear, linear, linear, linear,
          linear, linear, linear, linear, linear, linear, sine, sine]
  rate: [0.0, 0.0, 0.001, 0.001, -0.001, -0.001, 0.002, 0.002,
         -0.002, -0.002, 0.004, 0.004, -0.004, -0.004, 0.0, 0.0]   # relative change per second
  amplitude: 0.05      # the sine cases: γ (1 ± 5 %)
  period_s: 40.0
  start_s: 0.0
  base: null

experiment:
  name: robustness_drift
  cases:
    rate_0_feedback: {model: network, feedback: true}
    rate_0_static: {model: network, feedback: false}
    rate_p0.1_feedback: {model: network, feedback: true}
    rate_p0.1_static: {model: network, feedback: false}
    rate_m0.1_feedback: {model: network, feedback: true}
    rate_m0.1_static: {model: network, feedback: false}
    rate_p0.2_feedback: {model: network, feedback: true}
    rate_p0.2_static: {model: network, feedback: false}
    rate_m0.2_feedback: {model: network, feedback: true}
    rate_m0.2_static: {model: network, feedback: false}
    rate_p0.4_feedback: {model: network, feedback: true}
    rate_p0.4_static: {model: network, feedback: false}
    rate_m0.4_feedback: {model: network, feedback: true}
    rate_m0.4_static: {model: network, feedback: false}
    sine_5pct_40s_feedback: {model: network, feedback: true}
    sine_5pct_40s_static: {model: network, feedback: false}
