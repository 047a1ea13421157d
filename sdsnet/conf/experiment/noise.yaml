# @package _global_
# Noise as the seed paper's discussion states it (SPEC §0.4) on the two-link arm (SDS Λ = task.gain
# = 50, Δt_c = 0.01 s, exact model, no payload; the arm's protocol: hanging → (0, 0) → (0.6, 0) rad at
# 3 s, 6 s episode): bounded uniform noise of amplitude a at the controller inputs (rad and rad/s on
# the measured state) vs noise where w is integrated, of the same peak effect on ẇ (2 Λ ‖M̂‖ a / Δt_c
# N·m/s). The simulation and the speed field come from conf/task/arm.yaml.
# Run: python scripts/analyze.py experiment=noise
defaults:
  - /schema/experiment@experiment: noise
  - /protocol@experiment: arm_grasp
  - override /network: analytic   # the arm's analytic inverse (a learned arm network needs a region)
  - override /plant: arm

experiment:
  name: noise
  noise:
    gain: null                                # Λ; null: controller.gain (task.gain = 50)
    amplitudes: [0.001, 0.01, 0.1, 0.3, 1.0]  # a (rad, rad/s); SPEC §2.3 quotes a = 1e-3
    hold_steps: 1                             # a new draw every control instant
