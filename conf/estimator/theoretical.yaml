# K and Δ known (Ideal2D_T): the background covariance pushed through S, A K Aᵀ.
_target_: torchstereo.config.EstimatorSpec  # the estimator specification
                                            #   allowed: torchstereo.config.EstimatorSpec
name: theoretical        # which Hotelling SNR estimator
                         #   allowed: theoretical | known_difference | unknown_means
pooled: false            # known_difference: pool both classes with adjusted means
                         #   allowed: true | false
level: 0.95              # confidence level of the interval
                         #   unit: probability; allowed: (0, 1)
interval: auto           # auto: exact for Gaussian data (white noise through a linear S and T),
                         # else influence: the exact interval rescaled by the influence-function SE
                         # ratio of the decision variable, valid for non-Gaussian images; exact:
                         # always the Gaussian theory
                         #   allowed: auto | exact | influence
interval_sample: 4000    # images per class (the first ones) whose decision variables wᵀg give the
                         # skewness and kurtosis of the influence interval
                         #   unit: images; allowed: 0 (none: exact intervals only) or an
                         #     integer ≥ 100 (at most n_images are used)
pinv:                    # the pseudo-inverse rule of the covariance
  atol: null             # keep eigenvalues λ > atol (Matlab's pinv(K, atol); the paper: 1e-4); null
                         # with rtol null: the structural rank (eigenvalues above λmax·p·eps)
                         #   unit: data units²; allowed: null or number ≥ 0
  rtol: null             # keep eigenvalues λ > rtol·λmax
                         #   allowed: null or number ≥ 0
