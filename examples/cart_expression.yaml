# A cart on a line (position p, velocity v, force input) that must stop short of a wall, with
# the wall written as an `expression` barrier: h = 2 - p - 0.1*sin(3*p) keeps p below a
# slightly wavy limit near p = 2. Expression barriers are linearized by a Taylor expansion.
name: cart_expression
system:
  states: [p, v]
  inputs: [F]
  constants: {m: 1.5}
  dt: 0.1
  integrator: euler
  dynamics: {p: v, v: F/m}
  state_bounds: {lower: [-5, -3], upper: [5, 3]}
  input_bounds: {lower: [-3], upper: [3]}
barriers:
  - {type: expression, name: wall, h: "2 - p - 0.1*sin(3*p)"}
mpc:
  horizon: 20
  mcbf: 2
  gamma: [0.3, 0.3]
  Q: [10, 1]
  R: 0.1
  P: [10, 1]
  S: 1000
  target: [1.6, 0]
  distance_states: [p]
simulation:
  initial_state: [-2, 0]
  steps: 60
