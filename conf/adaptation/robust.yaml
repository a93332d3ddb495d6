# The robust defaults: the values of the `adaptation` schema itself (gsrl/settings.py,
# AdaptationSettings, where each key is documented): a population of 8 translators trained side by
# side on targets attached to the online μ (recomputed every update, the gradient through f's
# rollout), standardised inputs, scale-free selection with restarts, lr 3e-3 decaying to 1e-4 over
# the run. Why each value: benchmarks/README.md. This file sets only what an env chooses (its
# conf/env/*.yaml); override keys here or on the command line (adaptation.population=4).
scale_free_loss: ${env.scale_free_loss}
scale_free_delta: ${env.scale_free_delta}
rank_input: ${env.rank_input}
gradient_steps: ${env.gradient_steps}
circle_outputs: ${env.circle_outputs}
reflections: ${env.reflections}
max_grad_norm: ${env.max_grad_norm}
switched_share: ${env.switched_share}
batch_size: ${env.batch_size}
