# K and Δ known (Ideal2D_T): the background covariance pushed through S, A K Aᵀ.
_target_: torchstereo.config.EstimatorSpec
name: theoretical
pooled: false            # known_difference: pool both classes with adjusted means
level: 0.95              # confidence level of the exact interval
rtol: 1.0e-4             # pseudo-inverse tolerance (the paper's pinv tolerance)
