"""Shared fixtures."""

import builtins

import pytest


@pytest.fixture
def without_meshcat(monkeypatch):
    """Imports of ``meshcat`` fail within the test, as on a machine without the viz extra."""
    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "meshcat" or name.startswith("meshcat."):
            raise ImportError("No module named 'meshcat'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
