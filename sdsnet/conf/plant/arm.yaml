# Two-link planar arm in the vertical plane with gravity (SPEC §2.3): state (q1, q2, q1dot, q2dot),
# controls (tau1, tau2). Uniform 1 kg, 1 m links; lc = l/2 and I = m l²/12 are derived when omitted.
_target_: sdsnet.plants.arm.TwoLinkArm
params:
  m1: 1.0          # link masses (kg)
  m2: 1.0
  l1: 1.0          # link lengths (m)
  l2: 1.0
  friction: 0.0    # viscous joint friction (N m s)
  payload: 0.0     # point mass at the tip (kg) the arm carries from the start
  g: 9.81          # gravity (m/s²)
u_low: null        # torque box (N m), null = none
u_high: null
max_angle: 10.0    # |q| bound (rad) and |q̇| bound (rad/s): leaving them = diverged
max_speed: 100.0
