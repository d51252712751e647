"""Depth noise model of a stereo depth camera such as the RealSense D435 (pure numpy, seeded).

Each valid pixel (depth > 0) gets Gaussian noise with standard deviation
``sigma + sigma_z2 * z^2`` (stereo error grows with range squared), then a fraction ``dropout`` of
the valid pixels is set to 0 (no return). Pixels without a return stay 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class DepthNoise:
    """Noise parameters (metres, metres per metre^2, fraction)."""

    sigma: float = 0.0005
    sigma_z2: float = 0.0025
    dropout: float = 0.005

    def apply(self, depth: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        """Noisy copy of ``depth`` (H, W) float32 metres; draws from ``rng``."""
        d = np.asarray(depth, dtype=np.float32)
        valid = d > 0
        std = (self.sigma + self.sigma_z2 * d.astype(np.float64) ** 2).astype(np.float32)
        noisy = d + rng.standard_normal(d.shape, dtype=np.float32) * std
        if self.dropout > 0:
            noisy[rng.random(d.shape, dtype=np.float32) < self.dropout] = 0.0
        noisy[~valid] = 0.0
        np.maximum(noisy, 0.0, out=noisy)
        return noisy.astype(np.float32, copy=False)
