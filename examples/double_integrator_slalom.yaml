# A planar double integrator (exact zero-order-hold discretization, written out) weaving
# between four poles placed alternately above and below the straight line to the target,
# inside a channel |py| ≤ 1.3.
name: double_integrator_slalom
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
  state_bounds: {lower: [-8, -4, -2, -2], upper: [8, 4, 2, 2]}
  input_bounds: {lower: [-2, -2], upper: [2, 2]}
barriers:
  - {type: circle, name: pole_1, center: [-3, 0.45], radius: 0.7, position: [px, py]}
  - {type: circle, name: pole_2, center: [-1, -0.45], radius: 0.7, position: [px, py]}
  - {type: circle, name: pole_3, center: [1, 0.45], radius: 0.7, position: [px, py]}
  - {type: circle, name: pole_4, center: [3, -0.45], radius: 0.7, position: [px, py]}
  # The walls keep it weaving between the poles instead of around all of them.
  - {type: halfspace, name: left_bank, normal: [0, -1], offset: -1.3, position: [px, py]}
  - {type: halfspace, name: right_bank, normal: [0, 1], offset: -1.3, position: [px, py]}
mpc:
  horizon: 20
  mcbf: 1                   # the exact discretization puts ax in px: relative degree 1
  gamma: 0.3
  Q: [10, 10, 1, 1]
  R: 1
  P: [10, 10, 1, 1]
  S: 1000
  target: [5, 0, 0, 0]
  distance_states: [px, py]
simulation:
  initial_state: [-5, 0, 0, 0]
  steps: 120
