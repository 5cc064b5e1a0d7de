"""Seeded white-noise sources: Drake ``RandomSource`` s shaped by a ``MatrixGain``."""

from __future__ import annotations

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import MatrixGain, RandomSource

#: Sample period (s) of the held Gaussian samples that approximate continuous white noise.
NOISE_SAMPLE_PERIOD = 0.005


def noise_scaling(density, sample_period: float) -> np.ndarray:
    """Gain G (k, k) with G Gᵀ = density / h: maps N(0, I) samples held for h s to white noise
    of spectral density ``density`` (k, k) (variance density / h per sample)."""
    density = np.asarray(density, dtype=float)
    w, U = np.linalg.eigh(0.5 * (density + density.T))
    return U @ np.diag(np.sqrt(np.maximum(w, 0.0) / sample_period))


def add_noise(builder: DiagramBuilder, name: str, gain, sample_period: float) -> MatrixGain:
    """Add a Gaussian ``RandomSource`` named ``name`` (held for ``sample_period`` s, seeded by
    the diagram's ``SetRandomContext``) and the ``MatrixGain`` ``name + "_scaling"`` that shapes
    it (``gain`` (k, m): N(0, I_m) samples to the noise); returns the gain, whose output
    ``"y0"`` (k) is the noise."""
    gain = np.atleast_2d(np.asarray(gain, dtype=float))
    source = builder.AddNamedSystem(
        name, RandomSource(RandomDistribution.kGaussian, gain.shape[1], sample_period)
    )
    scaling = builder.AddNamedSystem(f"{name}_scaling", MatrixGain(gain))
    builder.Connect(source.GetOutputPort("output"), scaling.GetInputPort("u0"))
    return scaling
