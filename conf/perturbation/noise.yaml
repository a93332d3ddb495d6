# Additive Gaussian sensor noise: std in units of the old observation's half-range (env_id: null
# for raw units), clipped at clip standard deviations. Drawn from an RNG seeded by the env's
# reset(seed=), so seeded runs are reproducible; the evaluation grid uses the noise-free sensor.
_target_: gsrl.perturbations.Noise
env_id: ${env.id}
std: 0.02
clip: 4.0
