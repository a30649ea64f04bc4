# A kinematic bicycle (rear-axle reference), wheelbase L, passing a traffic cone.
# The steering *rate* is the input: with tan(delta) of an input, eq. (16b) predicts x_1 only
# to first order and the true plant can cut into the obstacle (README, "choices to know about").
name: bicycle
system:
  states: [x, y, psi, v, delta]
  inputs: [steer_rate, a]
  constants: {L: 0.5}
  dt: 0.1
  integrator: euler
  dynamics:
    x: v*cos(psi)
    y: v*sin(psi)
    psi: v/L*tan(delta)
    v: a
    delta: steer_rate
  state_bounds: {lower: [-10, -10, -10, -3, -0.6], upper: [10, 10, 10, 3, 0.6]}
  input_bounds: {lower: [-2, -3], upper: [2, 3]}
barriers:
  - {type: circle, name: cone, center: [0, 0.1], radius: 0.8, position: [x, y]}
mpc:
  horizon: 20
  mcbf: 2
  gamma: [0.3, 0.3]
  Q: [10, 10, 1, 1, 0.1]
  R: [1, 1]
  P: [10, 10, 1, 1, 0.1]
  S: 1000
  target: [4, 0, 0, 0, 0]
  distance_states: [x, y]
simulation:
  initial_state: [-4, 0, 0, 0, 0]
  steps: 80
