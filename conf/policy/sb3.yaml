# Any saved SB3 model: policy.path=/path/to/model.zip policy.algo=PPO
_target_: gsrl.policies.SB3Policy
path: ???
algo: DQN
env_id: ${env.id}
vecnormalize: null   # VecNormalize.save's .pkl (rl-baselines3-zoo's vecnormalize.pkl) if π was trained behind one
