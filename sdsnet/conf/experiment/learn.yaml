# @package _global_
# The main job under a plant-neutral name: python scripts/train.py experiment=learn plant=arm
# network=rbf perturbation=payload (outputs in outputs/learn/...).
defaults:
  - learn_bioreactor

experiment:
  name: learn
