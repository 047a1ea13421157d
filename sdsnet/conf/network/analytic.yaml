# The analytic inverse A⁻(q)(q̇ − b(q)) of the plant model; its parameters are the nominal plant's
# changed by the perturbation's model_params / model_scale. The plant is passed at runtime.
_target_: sdsnet.models.AnalyticInverse
