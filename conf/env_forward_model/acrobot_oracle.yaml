# @package env
# Acrobot with the true dynamics (env=acrobot forward_model=oracle picks this file; Hydra's
# "specializing configuration"): the loop's wrong fit there is the mirror image of the truth, and a
# member's gradient can run away (benchmarks/README.md, sessions 27-28). With the learned f, Acrobot
# keeps conf/env/acrobot.yaml's values, as measured. A command-line override still wins.
lookahead: 1        # λ: the oracle's rollouts are exact, so one step; 3 was not measured with these
reflections: true   # adaptation.reflections: the unforced double pendulum is mirror-symmetric
max_grad_norm: 1.0  # adaptation.max_grad_norm: a member's norm ran 0.05 → 2,000 in 50 updates
gradient_steps: 1   # adaptation.gradient_steps: as measured in sessions 28-30 (2: not measured with the oracle)
