# The paper's perturbation: [position, velocity] -> [2·velocity, position/2]
_target_: gsrl.perturbations.Linear
matrix: [[0.0, 2.0], [0.5, 0.0]]
offset: [0.0, 0.0]
