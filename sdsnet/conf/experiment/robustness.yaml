# @package _global_
# A robustness table: the Fig. 3 protocol on plants whose γ is off from the nominal one by several
# factors, with and without SDS feedback, in one batched rollout (one episode per case). Run it on
# a learned network with `python scripts/evaluate.py checkpoint=PATH experiment=robustness`, or on
# the analytic nominal model with `python scripts/train.py experiment=robustness`.
defaults:
  - /schema/experiment@experiment: tracking
  - /protocol@experiment: fig3
  - override /plant: bioreactor
  - override /perturbation: none

experiment:
  name: robustness
  cases:   # plant_scale: the true plant's parameter = factor × nominal
    gamma_x0.90_feedback: {model: network, feedback: true, plant_scale: {gamma: 0.90}}
    gamma_x0.90_static: {model: network, feedback: false, plant_scale: {gamma: 0.90}}
    gamma_x0.95_feedback: {model: network, feedback: true, plant_scale: {gamma: 0.95}}
    gamma_x0.95_static: {model: network, feedback: false, plant_scale: {gamma: 0.95}}
    gamma_x1.00_feedback: {model: network, feedback: true, plant_scale: {gamma: 1.00}}
    gamma_x1.00_static: {model: network, feedback: false, plant_scale: {gamma: 1.00}}
    gamma_x1.05_feedback: {model: network, feedback: true, plant_scale: {gamma: 1.05}}
    gamma_x1.05_static: {model: network, feedback: false, plant_scale: {gamma: 1.05}}
    gamma_x1.13_feedback: {model: network, feedback: true, plant_scale: {gamma: 1.13}}
    gamma_x1.13_static: {model: network, feedback: false, plant_scale: {gamma: 1.13}}
    gamma_x1.20_feedback: {model: network, feedback: true, plant_scale: {gamma: 1.20}}
    gamma_x1.20_static: {model: network, feedback: false, plant_scale: {gamma: 1.20}}
