"""How uncertain a prediction is: the largest ratio of a GP input's predicted std to that output's lengthscale.

For the benchmark workloads (issue 25) and their tests: run(), a call that predicts a trajectory, is made on
the numpy path with every moment-matching call watched; returns max over calls, outputs a and input
dimensions d of sqrt(Sigma_dd) / l_ad.
"""

from __future__ import annotations

import numpy as np

from tic_pilco import gp as gp_module
from tic_pilco import native_kernel


def input_spread(lengthscales, Sigma) -> float:
    """One moment-matching call's max over outputs a and input dimensions d of sqrt(Sigma_dd) / l_ad."""
    return float(np.max(np.sqrt(np.diag(Sigma))[None, :] / lengthscales))


def max_input_spread(run) -> float:
    original = gp_module.gaussian_moments
    spread = [0.0]

    def record(summary, mu, Sigma, grad=True, backend=None):
        spread[0] = max(spread[0], input_spread(summary.lengthscales, Sigma))
        return original(summary, mu, Sigma, grad=grad, backend=backend)

    gp_module.gaussian_moments = record
    native_kernel.set_backend("numpy")
    try:
        run()
    finally:
        gp_module.gaussian_moments = original
        native_kernel.set_backend(None)
    return spread[0]
