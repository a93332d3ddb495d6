# Several perturbations applied in order (gsrl.perturbations.Compose). Parts that take env_id scale
# themselves by the old observation box, so they belong before parts that reorder or mix channels.
# Default: noisy sensors, warped, then permuted.
_target_: gsrl.perturbations.Compose
parts:
  - _target_: gsrl.perturbations.Noise
    env_id: ${env.id}
    std: 0.02
  - _target_: gsrl.perturbations.Monotone
    env_id: ${env.id}
    kind: tanh
    scale: 1.0
    seed: 0
  - _target_: gsrl.perturbations.permute
    env_id: ${env.id}
    seed: 0
