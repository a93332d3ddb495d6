# The paper's settings (section 5): one translator, targets stored at insertion, hard target copy
# every 500 steps, 16 samples per step. Kept to reproduce the paper; see robust.yaml for the default.
_target_: gsrl.adaptation.AdaptationSettings
population: 1
hidden: 128
affine: false      # true: translator and decoder = affine map + tanh residual (README)
lr: 0.001
lr_final: null
lr_decay_steps: ${steps}
batch_size: 16
buffer_size: 10000
learning_starts: 16
train_freq: 1
gradient_steps: 1
horizon_power: 0.0
pairs_per_window: 1
epsilon: 0.02
explore_hold: 1
targets: stored
refresh_per_update: 0
target_network: hard
gradient: semi
tau: 1.0
target_update_every: 500
normalise_input: false
huber_delta: 1.0
selection_ema: 0.02
scale_free_selection: false
selection_margin: 0.1
reinit_ratio: 0.0
reinit_patience: 1000
