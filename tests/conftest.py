"""Shared fixtures; and one torch thread for the whole suite: on a shared 2-core machine more threads only spin."""

import pytest
import torch

from robonet.envs import terrains

torch.set_num_threads(1)


@pytest.fixture
def registry(monkeypatch):
    """A private copy of the terrain registry, so that a test's registrations do not leak into others."""
    monkeypatch.setattr(terrains, "TERRAINS", terrains.TERRAINS.copy())
    return terrains.TERRAINS
