# @package _global_
# How much pump wear SDS absorbs: the level steps on tanks whose pumps deliver a fraction `scales` of
# what they are commanded, with and without the dynamic feedback, one batched rollout. On the exact
# model of new pumps: sdsnet-train experiment=tanks_pumps; on a learnt model:
# sdsnet-evaluate checkpoint=outputs/learn/<run>/checkpoint.pt experiment=tanks_pumps
defaults:
  - /schema/experiment@experiment: tanks_pumps
  - /protocol@experiment: tanks_levels
  - override /plant: tanks
  - override /perturbation: none

experiment:
  name: tanks_pumps
  scales: [1.0, 0.9, 0.8, 0.7, 0.6, 0.5]
  pumps: [k1, k2]
