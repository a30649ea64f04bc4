# A 3-D double integrator (6 states, exact zero-order-hold discretization written out) flying
# from rest past a sphere written as an `expression` barrier, inside a box. The sphere sits
# slightly off the straight line to the target so that the barrier bends the path instead of
# stopping it in front (a circle on the start–target line is a deadlock, docs/choices.md).
name: double_integrator_3d
system:
  states: [px, py, pz, vx, vy, vz]
  inputs: [ax, ay, az]
  constants: {r: 1.0}
  dt: 0.1
  integrator: discrete
  dynamics:
    px: px + 0.1*vx + 0.005*ax
    py: py + 0.1*vy + 0.005*ay
    pz: pz + 0.1*vz + 0.005*az
    vx: vx + 0.1*ax
    vy: vy + 0.1*ay
    vz: vz + 0.1*az
  state_bounds: {lower: [-5, -5, -5, -2, -2, -2], upper: [5, 5, 5, 2, 2, 2]}
  input_bounds: {lower: [-2, -2, -2], upper: [2, 2, 2]}
barriers:
  - {type: expression, name: sphere, h: "px^2 + (py - 0.1)^2 + (pz - 0.1)^2 - r^2"}
mpc:
  horizon: 20
  mcbf: 1                   # the exact discretization puts the input in the position: degree 1
  gamma: 0.3
  Q: [10, 10, 10, 1, 1, 1]
  R: 1
  P: [10, 10, 10, 1, 1, 1]
  S: 1000
  target: [3, 0, 0, 0, 0, 0]
  distance_states: [px, py, pz]
simulation:
  initial_state: [-3, 0, 0, 0, 0, 0]
  steps: 80
