# o⁺ = M o + c. matrix: null draws a well-conditioned M (singular values in [1/2, 2] on the old
# normalised units) and c from seed; a given matrix must be square, invertible and have condition
# number <= max_condition (raw units), offset one entry per row (null: zeros for a given matrix).
_target_: gsrl.perturbations.affine
env_id: ${env.id}
seed: 0
matrix: null
offset: null
max_condition: 1000.0
