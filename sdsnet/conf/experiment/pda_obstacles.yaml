# @package _global_
# The PDA map plans around walls (SPEC §3.7): learn GDL, GCs and CCs by motor babbling, then drive
# the plant between start/target pairs with the diffusion field computed once per plan, the wall's
# GCs inhibited; report also no inhibition and a new obstacle added after learning (no retraining).
defaults:
  - /schema/experiment@experiment: pda_obstacles
  - override /plant: rotation2d
  - override /network: pda

network:
  kappa: true                  # drift-free plant: CCs rescaled to the action that crosses the edge
  fit: connections             # the planner reads the control connections (readout=velocity: their local fits)
  readout: nearest             # forward(q, v) of readout=velocity: the winner's local inverse
  local_q: false               # (a CC's mean pair holds no state)

experiment:
  name: pda_obstacles
  # learning: motor babbling
  babbling_steps: 60000        # action–response pairs (samples), SPEC §3.7
  babblers: 64                 # babbling plants in parallel (one batch per round)
  tau: 0.05                    # s each random action is held
  substeps: 10                 # Euler substeps per move (walls are detected per substep)
  action_scale: 1.0            # babbling actions uniform in [-a, a]^m
  # the world: rectangles [x0, x1, y0, y1]
  walls: [[0.48, 0.52, 0.0, 0.7]]            # present while learning and planning
  new_obstacle: [[0.64, 0.84, 0.25, 0.55]]   # added after learning (unseen), right half
  # evaluation
  pairs: 100                   # start/target pairs, drawn from a generator seeded with `seed`
  opposite_fraction: 0.5       # of the pairs with start and target on opposite sides of the wall
  margin: 0.03                 # pairs keep this distance from walls, obstacle and border
  min_distance: 0.2            # start–target distance at least this
  max_steps: 60                # control steps per episode
  step_s: 0.05                 # s each planned action is held (the CCs' edge_time: one edge per step)
  reach_radius: 0.03           # reached: in the target node's cell or this close to the target
  inhibition: edges            # edges | nodes | none: how obstacles inhibit diffusion
  readout: action              # action: Σ e_ij W_ij / Σ e_ij | velocity: v along the field -> forward(q, v)
  reset_on_contact: true       # a babbling plant that touches a wall or the border restarts at a random free state
