# The paper's settings (section 5), as they differ from the robust defaults (gsrl/settings.py):
# one translator, targets stored at insertion by a target copy of μ hard-copied every
# target_update_every (500) env steps, one update of 16 uniform samples per step, constant lr, raw inputs.
population: 1
lr: 0.001
lr_final: null
batch_size: 16
gradient_steps: 1
learning_starts: 16
pairs_per_window: 1
switched_share: 0.0
targets: stored
normalise_input: false
rank_input: false
scale_free_selection: false
scale_free_loss: false
reinit_ratio: 0.0
acting_average: 0.0
