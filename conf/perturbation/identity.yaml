# No change of encoding: a control (the translator should learn the identity)
_target_: gsrl.perturbations.Identity
