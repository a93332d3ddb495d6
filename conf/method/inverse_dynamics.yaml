# The paper's appendix B alternative: an inverse dynamics model f⁻¹(o_t, o_{t+1}) ≈ a_t trained on
# old-encoding transitions; μ is trained so that f⁻¹(μ(o⁺_t), μ(o⁺_{t+1})) predicts the action taken,
# plus beta × reconstruction. Uses the adaptation preset's translator and optimiser keys (hidden, lr,
# batch_size, buffer_size, learning_starts, normalise_input, huber_delta) with one translator;
# ignores forward_model, lookahead and GSRL's population, targets and selection keys.
_target_: gsrl.inverse_dynamics.InverseDynamicsRun
_partial_: true
name: inverse_dynamics
epsilon: 0.2      # exploration: the taken actions are the labels, so they must vary
model:            # f⁻¹: MLP on [o_t, Δo] -> action logits, cached like forward_model=learned
  _target_: gsrl.inverse_dynamics.learned_inverse_model
  _partial_: true
  env_id: ${env.id}
  cache_dir: ${cache_dir}
  transitions: 50000
  epsilon: 0.3
  full_state_init: ${env.full_state_init}
  holdout: 0.1
  hidden: 256
  layers: 3
  lr: 0.001
  epochs: 30
  batch_size: 256
  seed: 0
