# The environment's true dynamics, batched in torch (the paper's lookahead study, figure 6c).
_target_: gsrl.dynamics.oracle
_partial_: true
env_id: ${env.id}
