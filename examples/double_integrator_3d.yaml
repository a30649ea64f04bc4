# A double integrator in space (six states, forward Euler) flying past a ball to a target
# below its start, over a floor it must not go through: two barriers of relative degree 2,
# a sphere (a circle on three position states) and a half-space.
name: double_integrator_3d
system:
  states: [px, py, pz, vx, vy, vz]
  inputs: [ax, ay, az]
  dt: 0.1
  integrator: euler
  dynamics: {px: vx, py: vy, pz: vz, vx: ax, vy: ay, vz: az}
  state_bounds: {lower: [-4, -4, -1, -2, -2, -2], upper: [4, 4, 3, 2, 2, 2]}
  input_bounds: {lower: [-2, -2, -2], upper: [2, 2, 2]}
barriers:
  - {type: circle, name: ball, center: [0, 0.1, 0.5], radius: 0.7, position: [px, py, pz]}
  # The safe side is pz ≥ 0 (the normal points into the allowed region).
  - {type: halfspace, name: floor, normal: [0, 0, 1], offset: 0, position: [px, py, pz]}
mpc:
  horizon: 16
  mcbf: 2
  gamma: [0.4, 0.4]
  Q: [10, 10, 10, 1, 1, 1]
  R: 0.1
  P: [10, 10, 10, 1, 1, 1]
  S: 1000
  target: [2.5, 0, 0.2, 0, 0, 0]
  distance_states: [px, py, pz]
simulation:
  initial_state: [-2.5, 0, 1.0, 0, 0, 0]
  steps: 60
