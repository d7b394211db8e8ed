# Δ known, K estimated (Ideal2D_E, Stereo_2D, Ideal3D): γ·sqrt(T) and the exact χ² interval
# (docs/design.md, Known mean difference).
_target_: torchstereo.config.EstimatorSpec
name: known_difference
pooled: false            # known_difference: pool both classes with adjusted means
level: 0.95              # confidence level of the exact interval
rtol: 1.0e-4             # pseudo-inverse tolerance (the paper's pinv tolerance)
