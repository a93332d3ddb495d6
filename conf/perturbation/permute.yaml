# The old channels in a seeded order (never the identity). seed is the perturbation's own: the seeds
# of a study share one perturbation (draw one per run with 'perturbation.seed=${seed}').
_target_: gsrl.perturbations.permute
env_id: ${env.id}
seed: 0
