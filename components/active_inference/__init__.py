"""Active inference body perception and action (the seed model), pure numpy.

- :mod:`.free_energy`: the Laplace-encoded free energy F, its gradients, one Euler step.
- :mod:`.numerics`: the SVD pseudo-inverse, the limit-aware pull J⁺v, central differences.
- :mod:`.descent`: one controller's state (μ, μ′, a) stepped on F per tick of sim time.
- :mod:`.arm_model`: the arm's visual forward model g_v (3-D or 2-D) and reaching attractor.
- :mod:`.head_model`: the head's attractor towards the left image's centre.
- :mod:`.params`: parameters from ``defaults.toml``, a user file and ``--set`` overrides.
"""
