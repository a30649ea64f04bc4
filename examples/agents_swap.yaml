# Four planar double integrators on a circle of radius 2.5 m swap to the opposite points, each
# keeping a disc of radius 0.3 m clear of the others: the `agents` block generates the stacked
# 16-state system and the six pairwise barriers ‖p_i − p_j‖² − 0.6² ≥ 0 (the antipodal
# generator moves every start and target by a seeded offset of at most 5 cm, which breaks the
# exact symmetry that would leave all four waiting at the centre).
name: agents_swap
system:
  states: [x, y, vx, vy]
  inputs: [ax, ay]
  dt: 0.1
  integrator: euler
  dynamics: {x: vx, y: vy, vx: ax, vy: ay}
  state_bounds: {lower: [-5, -5, -3, -3], upper: [5, 5, 3, 3]}
  input_bounds: {lower: [-3, -3], upper: [3, 3]}
agents:
  separation: {radius: 0.3, position: [x, y]}
  antipodal: {count: 4, radius: 2.5, seed: 0}
mpc:
  horizon: 24
  mcbf: 2
  gamma: 0.4
  Q: [10, 10, 1, 1]           # one agent's weights, block-diagonal over the agents
  R: 1
  distance_states: [x, y]
simulation:
  steps: 60
