# The PDA-map toy plant q̇ = R(0.8 sin 2πx) diag(1 + 0.5 y, 1) u on the unit square (SPEC §3.7).
# Walls are obstacles of an experiment (e.g. experiment.walls of pda_obstacles), not of the plant.
_target_: sdsnet.plants.rotation2d.Rotation2D
params:
  rotation: 0.8   # ρ (rad): rotation angle amplitude, θ = ρ sin(2πx)
  stretch: 0.5    # σ: gain of u1 is 1 + σ y
u_low: null
u_high: null
