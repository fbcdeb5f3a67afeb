"""Test-session settings shared by all tests."""

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_ground_truth_cache(tmp_path_factory):
    """Coverage ground truths are cached in a folder of this test session, not ~/.cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("WOLF_CACHE_DIR", str(tmp_path_factory.mktemp("wolf_cache")))
    mp.delenv("WOLF_NO_CACHE", raising=False)
    yield
    mp.undo()
