# A planar triple integrator (jerk input, forward Euler): a position barrier has relative
# degree 3, so m_cbf = 3 uses the full DHOCBF chain (eq. (7)) with three decay rates; the
# coefficients come from the shift polynomial (eq. (15) as printed has a sign error here).
name: triple_integrator
system:
  states: [x, y, vx, vy, ax, ay]
  inputs: [jx, jy]
  dt: 0.1
  integrator: euler
  dynamics: {x: vx, y: vy, vx: ax, vy: ay, ax: jx, ay: jy}
  state_bounds: {lower: [-10, -10, -3, -3, -3, -3], upper: [10, 10, 3, 3, 3, 3]}
  input_bounds: {lower: [-10, -10], upper: [10, 10]}
barriers:
  - {type: circle, name: rock, center: [0, 0.1], radius: 0.8, position: [x, y], relative_degree: 3}
mpc:
  horizon: 20
  mcbf: 3
  gamma: [0.4, 0.4, 0.4]
  Q: [10, 10, 1, 1, 0.1, 0.1]
  R: 0.1
  P: [10, 10, 1, 1, 0.1, 0.1]
  S: 1000
  target: [3, 0, 0, 0, 0, 0]
  distance_states: [x, y]
simulation:
  initial_state: [-3, 0, 0, 0, 0, 0]
  steps: 80
