# Per-channel monotone warp of the old normalised units z = (o - centre) / half_range:
# kind tanh: ±tanh(g·z); kind cubic: ±(z + g·z³); gains g within a factor 2 of scale, signs and
# gains drawn from seed.
_target_: gsrl.perturbations.Monotone
env_id: ${env.id}
kind: tanh
scale: 2.0
seed: 0
