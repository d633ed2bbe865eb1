"""The coherence measure of experiments/saturation_onset.py.

(experiments/FINDINGS.md: why DDPG-family actors saturate)
"""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments.saturation_onset import gradient_coherence  # noqa: E402


def test_gradient_coherence_separates_shared_from_random_directions():
    g = torch.Generator().manual_seed(0)
    shared = torch.tensor([0.3, -0.1]) * torch.rand(256, 1, generator=g)  # one direction, varying sizes
    assert abs(gradient_coherence(shared) - 1.0) < 1e-6
    opposed = torch.cat([shared, -shared])
    assert gradient_coherence(opposed) < 1e-6
    rand = torch.randn(256, 2, generator=g)
    assert gradient_coherence(rand) < 0.2  # ~ 1 / sqrt(256) for independent directions
