# The PDA map (SPEC §3): GDL nodes + geometrical connections + interneurons + control connections.
# n, m and the region (region_low / region_high) are passed at runtime by the experiment.
_target_: sdsnet.models.pda.PDAMap
input: affine              # the local read-out is affine in q̇ (the only kind PDAMap has)
seed: ${seed}          # network.generator (from the run's top-level seed)
units: 150                 # GDL nodes (neural gas), or the most a GNG grows to
gdl: neural_gas            # neural_gas | gng
ng_eps: [0.5, 0.005]       # neural-gas step ε, annealed initial -> final (SPEC §4.3)
ng_lambda: [10.0, 0.01]    # neural-gas neighbourhood range λ (ranks), annealed
edge_age: [20.0, 200.0]    # TRN: edges of the winner older than T die, T annealed
anneal_steps: null         # samples over which ε, λ, T anneal; null: the experiment's learning budget
gng_eps_b: 0.2             # GNG (Fritzke 1995) defaults, SPEC §4.3
gng_eps_n: 0.006
gng_age_max: 50
gng_insert_every: 100
gng_alpha: 0.5
gng_decay: 0.995
kappa: false               # true: rescale CCs to the action that crosses the whole edge (drift-free plants only)
edge_time: 0.05            # s: the time a κ-rescaled CC takes along its edge; planner speed scale
ridge: 1.0e-6              # relative ridge of the local affine inverse u = P_i q̇ + s_i
blend: 1                   # readout=nearest: nearest nodes blended (1: winner only)
coverage_width: null       # σ of the GDL activities (smooth read-out, coverage) in normalised units; null: the cell size N^(-1/n)
neighbour_weight: 0.5      # weight of the GC neighbours' control connections in a node's affine fit
count_weighted: false      # weigh each connection's mean pair by its number of samples
fit: correlation           # local affine inverses from: connections (CC mean pairs) | correlation (node's Hebbian correlations)
readout: smooth            # forward: smooth (activity-weighted blend over the active node's GC neighbourhood) | nearest (winner, or `blend` nearest)
local_q: true              # the local inverses are also linear in the state: u = P_i q̇ + G_i x + s_i (needs fit=correlation)
