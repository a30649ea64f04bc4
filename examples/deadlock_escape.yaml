# The paper's unicycle in front of a square whose face is square to the path, the target
# behind it: without the escape every local MPC stops at the face (3.8 m short, STALLED). With
# `mpc.escape: true` the stalled plan is solved again from sampled input sequences and the
# plan of least merit, a detour, is applied (docs/deadlocks.md).
name: deadlock_escape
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
    vertices: [[-0.8, -0.8], [0.8, -0.8], [0.8, 0.8], [-0.8, 0.8]]
    position: [x, y]
mpc:
  horizon: 24
  mcbf: 2
  gamma: 0.4
  Q: 10
  R: 1
  P: 10
  S: 1000
  target: [3, 0, 0, 0]
  distance_states: [x, y]
  escape: {seeds: 8, trigger: stalled, seed: 0}
simulation:
  initial_state: [-3, 0, 0, 0]
  steps: 100
