# Δ known, K estimated (Ideal2D_E, Stereo_2D, Ideal3D): γ·sqrt(T) and the exact χ² interval
# (docs/design.md, Known mean difference).
_target_: torchstereo.config.EstimatorSpec
name: known_difference
pooled: false            # known_difference: pool both classes with adjusted means
level: 0.95              # confidence level of the interval
interval: auto           # auto: exact for Gaussian data (white noise, linear S and T), else
                         # influence (the exact interval rescaled for non-Gaussian images)
interval_sample: 4000    # images per class whose decision variables measure the shape
pinv:                    # pseudo-inverse rule; both null: the structural rank, eigenvalues
  atol: null             # above λmax·p·eps. atol: keep λ > atol (data units², Matlab's
  rtol: null             # pinv(K, atol); the paper: 1e-4); rtol: keep λ > rtol·λmax
