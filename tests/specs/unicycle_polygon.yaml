# The paper's unicycle (Sec. IV) with a convex quadrilateral in place of the unit disc.
name: unicycle_polygon
system:
  states: [x, y, theta, v]
  inputs: [omega, a]
  dt: 0.1
  integrator: euler
  dynamics: {x: v*cos(theta), y: v*sin(theta), theta: omega, v: a}
  state_bounds: {lower: [-10, -10, -10, -10], upper: [10, 10, 10, 10]}
  input_bounds: {lower: [-7, -5], upper: [7, 5]}
barriers:
  - type: polygon
    name: block
    vertices: [[-1.0, 0.1], [0.1, -0.9], [1.0, 0.0], [-0.1, 1.0]]
    position: [x, y]
mpc:
  horizon: 24
  mcbf: 2
  gamma: [0.4, 0.4]
  Q: 10
  R: 1
  P: 10
  S: 1000
  target: [3, 0.01, 0, 0]
  distance_states: [x, y]
simulation:
  initial_state: [-3, 0, 0, 0]
  steps: 45
solver: osqp
