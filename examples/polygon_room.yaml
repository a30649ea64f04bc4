# A double integrator crossing a room with polygon walls: the outer walls, and a partition at
# x = 0 whose two segments leave a doorway; a crate stands in the first half of the room.
# Every wall is a convex polygon and h is its signed distance (positive outside).
name: polygon_room
system:
  states: [px, py, vx, vy]
  inputs: [ax, ay]
  dt: 0.1
  integrator: euler
  dynamics: {px: vx, py: vy, vx: ax, vy: ay}
  state_bounds: {lower: [-6, -6, -2, -2], upper: [6, 6, 2, 2]}
  input_bounds: {lower: [-2, -2], upper: [2, 2]}
barriers:
  - type: polygon
    name: south
    vertices: [[-5, -3.3], [5, -3.3], [5, -3], [-5, -3]]
    position: [px, py]
  - type: polygon
    name: north
    vertices: [[-5, 3], [5, 3], [5, 3.3], [-5, 3.3]]
    position: [px, py]
  - type: polygon
    name: wall_low
    vertices: [[-0.15, -2.9], [0.15, -2.9], [0.15, -0.8], [-0.15, -0.8]]
    position: [px, py]
  - type: polygon
    name: wall_high
    vertices: [[-0.15, 0.9], [0.15, 0.9], [0.15, 2.9], [-0.15, 2.9]]
    position: [px, py]
  - type: polygon
    name: crate
    vertices: [[-2.6, -1.3], [-1.6, -1.6], [-1.3, -0.5], [-2.2, -0.1]]
    position: [px, py]
mpc:
  horizon: 20
  mcbf: 2
  gamma: [0.4, 0.4]
  Q: [10, 10, 1, 1]
  R: 1
  P: [10, 10, 1, 1]
  S: 1000
  target: [3.5, 0.3, 0, 0]
  distance_states: [px, py]
simulation:
  initial_state: [-4, -1.5, 0, 0]
  steps: 90
