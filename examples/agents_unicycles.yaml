# Three of the paper's unicycles (agents.model: the built-in spec, with its obstacle of radius
# 1 at the origin, copied for every agent) trade places across it: each agent's start and
# target are listed, and every pair keeps 2 × 0.25 m apart.
name: agents_unicycles
agents:
  model: unicycle
  separation: {radius: 0.25, position: [x, y]}
  members:
    - {initial_state: [-3, 0, 0, 0], target: [3, 0.01, 0, 0]}
    - {initial_state: [3, 0.5, 3.1416, 0], target: [-3, 0.5, 3.1416, 0]}
    - {initial_state: [0, -3, 1.5708, 0], target: [0, 3, 1.5708, 0]}
mpc:
  horizon: 24
  mcbf: 2
  gamma: 0.4
  Q: [10, 10, 1, 1]
  R: 1
  P: [10, 10, 1, 1]
  distance_states: [x, y]
simulation:
  steps: 70
