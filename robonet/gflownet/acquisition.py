"""Acquisition functions: how much a design is worth evaluating, from a score model's mean and std.

An active sampler (:mod:`robonet.gflownet.active`) trains its generator on an acquisition of the
score model's prediction rather than on the prediction alone, so that designs the model is unsure
about keep some pull: the upper confidence bound μ + κσ (Jain et al., ICML 2022, use κ ≈ 0.1) or
the expected improvement over the best score so far. Both take tensors and return one value per
design, in the units of the score.
"""

from __future__ import annotations

import math

import torch

__all__ = ["ACQUISITIONS", "expected_improvement", "upper_confidence_bound"]


def upper_confidence_bound(mean: torch.Tensor, std: torch.Tensor, *, kappa: float = 0.1) -> torch.Tensor:
    """μ + κσ, elementwise (κ >= 0; κ = 0 is the mean alone)."""
    if not kappa >= 0:
        raise ValueError(f"kappa must be >= 0, got {kappa!r}")
    return mean + kappa * std


def expected_improvement(mean: torch.Tensor, std: torch.Tensor, *, best: float, xi: float = 0.0) -> torch.Tensor:
    """E[max(Y − best − ξ, 0)] for Y ~ N(μ, σ²): (μ − best − ξ) Φ(z) + σ φ(z), z = (μ − best − ξ)/σ.

    Where σ = 0 it is max(μ − best − ξ, 0).
    """
    if not xi >= 0:
        raise ValueError(f"xi must be >= 0, got {xi!r}")
    gain = mean - best - xi
    safe = std.clamp(min=1e-12)
    z = gain / safe
    cdf = 0.5 * (1 + torch.erf(z / math.sqrt(2)))
    pdf = torch.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
    return torch.where(std > 0, gain * cdf + safe * pdf, gain.clamp(min=0))


ACQUISITIONS = ("ucb", "ei")
"""The acquisitions by the name the active sampler takes."""
