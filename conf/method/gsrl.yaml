# GSRL (the default): keep the source policy π and learn a translator μ with μ(o⁺) ≈ o
# (settings: the adaptation, forward_model, lookahead and beta keys).
_target_: gsrl.adaptation.GSRLRun
_partial_: true
name: gsrl
