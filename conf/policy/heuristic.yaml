# Analytic MountainCar controller (push in the direction of the velocity): no training needed.
_target_: gsrl.policies.MountainCarHeuristic
