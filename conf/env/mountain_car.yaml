id: MountainCar-v0
full_state_init: true      # training env resets uniformly over the state space (paper, section 5)
max_episode_steps: null    # null: gymnasium's registered limit (200)
