# Polynomial features, recursive least squares (sdsnet_tanks.network.PolyInverse).
# n, m and the region (region_low / region_high) are passed at runtime by the experiment.
_target_: sdsnet_tanks.network.PolyInverse
input: affine        # affine: φ = ψ(q) ⊗ (1, q̇) | generic: ψ(q, q̇)
seed: ${seed}
qdot_scale: 0.1      # q̇ normalisation (m/s)
degree: 3            # monomials of total degree ≤ 3 in the normalised levels
forgetting: 1.0      # ρ: 1 keeps every pair
ridge: 1.0e-6        # δ, relative to the normal equations' mean diagonal
