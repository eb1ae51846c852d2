"""The package's public names resolve (the interface other code builds on)."""

import pytest

import activetouch
import envs_mjx


@pytest.mark.fast
def test_every_exported_name_resolves():
    for name in activetouch.__all__:
        assert getattr(activetouch, name) is not None, name
    for name in envs_mjx.__all__:
        assert getattr(envs_mjx, name) is not None, name
