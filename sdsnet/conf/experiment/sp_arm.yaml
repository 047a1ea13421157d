# @package _global_
# Sign-properness of the arm model under grasp and release (SPEC §0.3, §2.3): D = A_true ∂p/∂ẋ
# on the acceleration block (= M_true⁻¹ M̂), λ_min(D + Dᵀ) over a grid of the state, Euclidean and
# in the model-inertia metric (M̂ D + (M̂ D)ᵀ). Run: python scripts/analyze.py experiment=sp_arm
# [checkpoint=PATH] (a checkpoint's network replaces the analytic models of the cases). The arm's
# simulation and controller settings come from conf/task/arm.yaml.
defaults:
  - /schema/experiment@experiment: sp_arm
  - override /network: analytic   # the arm's analytic inverse (a learned arm network needs a region)
  - override /plant: arm

experiment:
  name: sp_arm
  grid:                                          # one value per state (q1, q2, q1dot, q2dot)
    low: [-3.14159265, -3.14159265, -1.0, -1.0]
    high: [3.14159265, 3.14159265, 1.0, 1.0]
    points: [9, 73, 3, 3]                        # q2 every 5° (includes the stretched arm q2 = 0)
    samples: null                                # or N random states from the box instead of the grid
  sp_cases:                                      # parameters of the model and of the true plant (over nominal)
    exact: {model: {}, plant: {}}
    grasp_0.5kg: {model: {}, plant: {payload: 0.5}}
    grasp_2kg: {model: {}, plant: {payload: 2.0}}
    grasp_100kg: {model: {}, plant: {payload: 100.0}}
    release_0.5kg: {model: {payload: 0.5}, plant: {}}
    release_2kg: {model: {payload: 2.0}, plant: {}}
