# A planar double integrator threading between two discs and an ellipse.
name: double_integrator
system:
  states: [px, py, vx, vy]
  inputs: [ax, ay]
  dt: 0.1
  integrator: discrete
  dynamics:
    px: px + 0.1*vx + 0.005*ax
    py: py + 0.1*vy + 0.005*ay
    vx: vx + 0.1*ax
    vy: vy + 0.1*ay
  state_bounds: {lower: [-6, -6, -2, -2], upper: [6, 6, 2, 2]}
  input_bounds: {lower: [-2, -2], upper: [2, 2]}
barriers:
  - {type: circle, name: disc_a, center: [-1.5, 0.3], radius: 0.6, position: [px, py]}
  - {type: circle, name: disc_b, center: [1.5, -0.4], radius: 0.6, position: [px, py]}
  - {type: ellipse, name: wall, center: [0, 1.6], semi_axes: [1.2, 0.5], angle: 0.3, position: [px, py]}
mpc:
  horizon: 16
  mcbf: 1
  gamma: 0.3
  Q: [10, 10, 1, 1]
  R: 1
  P: [10, 10, 1, 1]
  S: 1000
  target: [4, 0, 0, 0]
  distance_states: [px, py]
simulation:
  initial_state: [-4, 0, 0, 0]
  steps: 80
solver: osqp
