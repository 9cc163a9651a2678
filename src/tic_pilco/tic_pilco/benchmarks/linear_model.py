"""An exact linear-Gaussian dynamics model with the GP's moment layout (tests and benchmarks only).

Delta = G z + g + w, w ~ N(0, Q), z the model's whole input (state, then action): for Gaussian z its
moments are exact, so a propagation through it can be checked against Monte Carlo, and it has every
derivative tic_pilco.gp.GPDynamicsModel.predict_moments returns (dMdm_ds included, zero here).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


class LinearGaussianModel:
    def __init__(self, G, g, Q):
        self.G, self.g, self.Q = np.asarray(G, dtype=float), np.asarray(g, dtype=float), np.asarray(Q, dtype=float)

    def predict_moments(self, m, s, grad=True):
        G = self.G
        E, Dz = G.shape
        r = SimpleNamespace(M=G @ m + self.g, S=G @ s @ G.T + self.Q, C=s @ G.T, dM_dm=G)   # dM_dm always, as the GP
        if grad:
            r.dM_ds = np.zeros((E, Dz, Dz))
            r.dS_dm, r.dS_ds = np.zeros((E, E, Dz)), np.einsum("ea,fb->efab", G, G)
            r.dC_dm, r.dC_ds = np.zeros((Dz, E, Dz)), np.einsum("ac,eb->aecb", np.eye(Dz), G)
            r.dMdm_ds = np.zeros((E, Dz, Dz, Dz))
        return r

    def sample_delta(self, z, rng):
        """Samples of Delta for the rows of z (N, Dz)."""
        noise = rng.multivariate_normal(np.zeros(self.Q.shape[0]), self.Q, size=z.shape[0])
        return z @ self.G.T + self.g + noise
