# The paper's unicycle tracking a reference that runs from the start to the goal in 4 s,
# straight through the obstacle: the target is an expression of the time t (s), and the
# DHOCBF keeps the tracked path around the disc. ramp(t) = clamp(t/4, 0, 1), written with abs.
name: reference_tracking
system:
  states: [x, y, theta, v]
  inputs: [omega, a]
  constants: {T: 4.0}
  dt: 0.1
  integrator: euler
  dynamics: {x: v*cos(theta), y: v*sin(theta), theta: omega, v: a}
  state_bounds: {lower: [-10, -10, -10, -10], upper: [10, 10, 10, 10]}
  input_bounds: {lower: [-7, -5], upper: [7, 5]}
barriers:
  - {type: circle, name: obstacle, center: [0, 0], radius: 1, position: [x, y]}
mpc:
  horizon: 24
  mcbf: 2
  gamma: [0.4, 0.4]
  Q: [10, 10, 0, 1]
  R: 1
  P: [10, 10, 0, 1]
  S: 1000
  target:
    - "-3 + 6*(abs(t/T) - abs(t/T - 1) + 1)/2"
    - "0.01*(abs(t/T) - abs(t/T - 1) + 1)/2"
    - 0
    - 0
  distance_states: [x, y]
simulation:
  initial_state: [-3, 0, 0, 0]
  steps: 60
