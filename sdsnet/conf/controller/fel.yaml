# Feedback-error learning (Kawato 1987; SPEC §4.1) with a learned inverse p_θ:
# u = p_θ(q, v(q)) + K (q* − q); the model learns from (q, v, u_ff + u_fb) every learn_every instants.
_target_: sdsnet.control.baselines.FeedbackErrorLearning
feedback_gain: 1.0     # K = k · ∂p_θ/∂q̇ at the start (a proportional feedback at rate k, 1/s), or an (m, n) matrix
learn: true            # update the model online from the feedback error
learn_every: 10        # one network update per N control instants (their pairs as a batch)
clip: false
