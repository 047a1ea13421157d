# @package _global_
# SDS beside its comparison controllers (SPEC §2.5, §4.1, §4.7): same plant, model, speed field and
# Λ·Δt_c = 0.5 — static inverse, SDS, PI on the integrated speed-field error, first-order DOB,
# time-delay control — on experiment=fig3 (bioreactor, model γ/1.13, Λ = 1) and experiment=arm_grasp
# (2 kg payload unknown to the model, Λ = 50); FEL beside SDS with a learned RBF network (fitted
# offline to the approximate bioreactor model). Each benchmark is the shipped experiment config.
# Run: python scripts/train.py experiment=compare
experiment:
  name: compare
  runner: sdsnet.run.compare.run
  controllers: [static, sds, pi, dob, tdc]
  benchmarks:                   # name -> overrides applied to that experiment's config
    fig3:
      overrides: [controller.gain=1.0]       # Λ·Δt_c = 0.5 at Δt_c = 0.5 s
    arm_grasp:
      overrides: [controller.gain=50.0]      # Λ·Δt_c = 0.5 at Δt_c = 0.01 s
  fel:                          # feedback-error learning with a learned network (null: skip)
    benchmark: fig3
    feedback_gain: 1.0          # K = k · ∂p_θ/∂q̇ at the start (a proportional feedback at rate k, 1/s)
    learn_every: 10             # one network update per 10 control instants (their pairs as a batch)
    region_low: [0.05, 0.55]    # operating region of the network (c1, c2), as experiment=learn_bioreactor
    region_high: [0.35, 0.95]
    pretrain_samples: 4000      # offline fit to the approximate model over the region
    pretrain_qdot: 0.05         # |q̇| range of the fit
    network:
      _target_: sdsnet.models.rbf.RBFInverse
      input: affine
      units: 64
      update: rls
      forgetting: 0.8           # per learn call: the online FEL steps outweigh the offline fit over time
