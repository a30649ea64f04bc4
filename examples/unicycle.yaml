# The case study of Liu, Zeng, Sreenath, Belta (ACC 2023), Sec. IV, exactly (the built-in
# `impc simulate unicycle` is this file). m_cbf = 2 at γ = 0.4: the robot goes around the disc.
name: unicycle
system:
  states: [x, y, theta, v]
  inputs: [omega, a]
  dt: 0.1
  integrator: euler
  dynamics: {x: v*cos(theta), y: v*sin(theta), theta: omega, v: a}
  state_bounds: {lower: [-10, -10, -10, -10], upper: [10, 10, 10, 10]}
  input_bounds: {lower: [-7, -5], upper: [7, 5]}
barriers:
  - {type: circle, name: obstacle, center: [0, 0], radius: 1, position: [x, y], relative_degree: 2}
mpc:
  horizon: 24
  mcbf: 2
  gamma: [0.4, 0.4]
  Q: 10
  R: 1
  P: 10
  S: 1000
  target: [3, 0.01, 0, 0]
  input_ref: [0, 0]
  omega_ref: 1
  distance_states: [x, y]
  convergence: {policy: paper, abs: 1.0e-4, rel: 1.0e-2, max_iterations: 1000}
  # The iteration as the defaults have it, spelled out: the consistent linearization under an
  # input trust region (a step ends when a QP predicts less than 0.3 % of the merit to gain),
  # with the elastic state box. `linearization: previous-iterate` is the paper's Eq. (16b).
  linearization: sqp
  globalization: {method: trust-region, radius: 2.0, decrease: 3.0e-3}
  elastic: {weight: 1.0e4}
simulation:
  initial_state: [-3, 0, 0, 0]
  steps: 45
