# Δ is the difference of the class means (Stereo_V with MIP): unbiased SNR² and the exact
# noncentral-F interval (docs/design.md, Unknown means).
_target_: torchstereo.config.EstimatorSpec
name: unknown_means
pooled: false            # known_difference: pool both classes with adjusted means
level: 0.95              # confidence level of the exact interval
rtol: 1.0e-4             # pseudo-inverse tolerance (the paper's pinv tolerance)
