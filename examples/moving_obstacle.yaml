# A double integrator crossing the path of a disc that moves across the straight line from
# the start to the target: the disc's centre is an expression of the time t (s), so every
# prediction step k of the step taken at time t sees it at t + k·dt. Its lane `ox` is a
# run-time parameter (default 0): `ctrl.step(x, t=..., parameters={"ox": 0.4})`.
name: moving_obstacle
system:
  states: [px, py, vx, vy]
  inputs: [ax, ay]
  dt: 0.1
  integrator: euler
  dynamics: {px: vx, py: vy, vx: ax, vy: ay}
  state_bounds: {lower: [-6, -6, -2, -2], upper: [6, 6, 2, 2]}
  input_bounds: {lower: [-2, -2], upper: [2, 2]}
parameters: {ox: 0.0}
barriers:
  # Crosses y = 0 at t = 2 s, when the robot gets there.
  - {type: circle, name: crossing, center: [ox, "-1.6 + 0.8*t"], radius: 0.5, position: [px, py]}
mpc:
  horizon: 20
  mcbf: 2
  gamma: [0.4, 0.4]
  Q: [10, 10, 1, 1]
  R: 1
  P: [10, 10, 1, 1]
  S: 1000
  target: [3, 0, 0, 0]
  distance_states: [px, py]
simulation:
  initial_state: [-3, 0, 0, 0]
  steps: 80
