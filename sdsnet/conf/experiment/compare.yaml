# @package _global_
# SDS beside its comparison controllers (SPEC §2.5, §4.1, §4.7): same plant, model, speed field and
# Λ·Δt_c = 0.5 — static inverse, SDS, PI on the integrated speed-field error, first-order DOB,
# time-delay control (conf/controller/<name>.yaml, Λ = the benchmark's task.gain) — on
# experiment=fig3 (bioreactor, model γ/1.13, Λ = 1) and experiment=arm_grasp (2 kg payload unknown
# to the model, Λ = 50); FEL (conf/controller/fel.yaml) beside SDS, each with an RBF it learnt online
# (SDS: the main job; FEL: from its own feedback error, k swept), on the plant 13 % off in γ. Each benchmark is the shipped experiment
# config, run by its own experiment class (the same protocol, noise and perturbation events).
# Run: python scripts/train.py experiment=compare
defaults:
  - /schema/experiment@experiment: compare

experiment:
  name: compare
  controllers: [static, sds, pi, dob, tdc]   # options of conf/controller/
  controller_settings: {}       # name -> keys over its conf/controller/<name>.yaml, e.g. {fel: {feedback_gain: 0.5}}
  benchmarks:                   # shipped experiment -> overrides applied to its config
    fig3:
      overrides: [task.gain=1.0]     # Λ·Δt_c = 0.5 at Δt_c = 0.5 s
    arm_grasp:
      overrides: [task.gain=50.0]    # Λ·Δt_c = 0.5 at Δt_c = 0.01 s
  fel:                          # controllers with a learned network (controllers: [] to skip)
    benchmark: fig3
    controllers: [sds, fel]     # each with its own network: rows sds_<option>, fel_<option>_k<gain>
    reference: sds              # ... compared with SDS on the exact model
    learn: online               # online: learnt from interaction (SDS: the main job; FEL: its own feedback
                                # error after the same babbling, same budget) | offline: fitted to the model
    network_option: rbf         # learn=online: the conf/network/ option (python scripts/train.py network=rbf)
    train_overrides: []         # learn=online: keys over experiment=learn_bioreactor (e.g. experiment.train.episodes=24)
    overrides: [perturbation=task]   # learn=online: the evaluation plant, 13 % off in γ as in the main job
    feedback_gains: [0.25, 0.5, 1.0, 2.0, 4.0]   # FEL's k (u_fb = k P̂₀ (q* − q)), one row each; the best is named
    label: learned_rbf          # learn=offline: the rows' suffix, the network below fitted offline
    region_low: null            # operating region of the network: null = the benchmark's task (bioreactor:
    region_high: null           # [0.05, 0.55] .. [0.35, 0.95], as experiment=learn_bioreactor)
    pretrain_samples: 4000      # learn=offline: fit to the approximate model over the region
    pretrain_qdot: 0.05         # |q̇| range of the fit
    network:
      _target_: sdsnet.models.rbf.RBFInverse
      input: affine
      units: 64
      update: rls
      forgetting: 0.8           # per learn call: the online FEL steps outweigh the offline fit over time
