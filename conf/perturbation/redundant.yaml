# A different number of channels: `sensors` seeded mixes of all old channels (null: one more than
# the old observation has) followed by `dead` constant channels of value dead_value.
# MountainCar: three mixed sensors and a dead one, o⁺ ∈ R⁴ for o ∈ R².
_target_: gsrl.perturbations.redundant
env_id: ${env.id}
seed: 0
sensors: null
dead: 1
dead_value: 0.0
