# The paper's forward model: MLP 3×256 ReLU on [o, one-hot a] -> Δo, normalised, MSE, Adam.
# Trained on old-encoding transitions of the source policy (ε-greedy), cached per configuration.
_target_: gsrl.dynamics.learned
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
epochs: 30             # at a rate decayed to 0 over them (gsrl.dynamics.fit)
batch_size: 256
seed: 0
dtype: auto   # hidden layers' precision at run time: auto (bfloat16 on a CPU with AMX or AVX512-BF16, else float32) | bfloat16 | float32
