# Robust defaults (see README, "Robust recovery"): a population of translators trained side by side,
# fresh targets recomputed every update and differentiated through the forward model's rollout
# (gradient: full, so no target translator), standardised inputs; 4 target pairs per sampled window
# (16 windows per update, one rollout each) and lr decaying to 1e-4.
_target_: gsrl.adaptation.AdaptationSettings
population: 8
hidden: 128
lr: 0.003
lr_final: 0.0001
lr_decay_steps: ${steps}
batch_size: 64
buffer_size: 10000
learning_starts: 200
train_freq: 1
gradient_steps: 1
horizon_power: 0.0
pairs_per_window: 4
epsilon: 0.02
explore_hold: 1
targets: recompute
refresh_per_update: 0
target_network: "off"   # quoted: a bare off is YAML for false
gradient: full
tau: 0.01
target_update_every: 500
normalise_input: true
huber_delta: 1.0
selection_ema: 0.02
scale_free_selection: true
scale_free_loss: auto   # on with the oracle (exact f), off with a learned f
selection_margin: 0.1
reinit_ratio: 2.0
reinit_patience: 1000
acting_average: auto   # 0.005 with a learned f, off with the oracle
