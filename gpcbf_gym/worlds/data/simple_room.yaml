# A small example world file (schema: gpcbf_gym/worlds/loaders.py, docs/design.md "The environments").
name: simple-room
bounds: [0.0, 0.0, 6.0, 5.0]
start: [1.0, 1.0, 0.0]
goals: [[5.0, 1.0], [5.0, 4.0], [1.0, 4.0]]
goal_radius: 0.3
obstacles:
  - {type: circle,  center: [3.0, 2.5], radius: 0.5}
  - {type: box,     center: [4.6, 2.5], size: [0.4, 1.0], angle: 0.3}
  - {type: polygon, points: [[1.5, 3.0], [2.3, 3.0], [2.3, 3.6], [1.9, 3.3], [1.5, 3.6]]}
