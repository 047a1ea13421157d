# Two coupled tanks filled by two pumps (sdsnet_tanks.plant.TwoTanks); levels in m, flows in m³/s.
_target_: sdsnet_tanks.plant.TwoTanks
params:
  area: 1.0     # S, the tanks' cross-section (m²)
  k1: 1.0       # pump efficiencies (1: as commanded)
  k2: 1.0
  c1: 0.5       # outlet coefficients (Torricelli)
  c2: 0.4
  c12: 0.3      # the connecting pipe
u_low: [0.0, 0.0]   # a pump only fills
u_high: [2.0, 2.0]
