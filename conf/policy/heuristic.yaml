# An analytic controller of env.id (gsrl.policies.HEURISTICS): no training needed.
# MountainCar: push with the velocity; CartPole: push toward the falling pole; Acrobot: torque with θ̇2.
_target_: gsrl.policies.heuristic
env_id: ${env.id}
