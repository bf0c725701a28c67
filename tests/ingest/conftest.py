"""Fixtures for the ingest tests: the sample run logs and corrupted copies of them."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from ingest_helpers import SAMPLES, mutated, sample


@pytest.fixture(scope="session")
def campaign():
    from ftbsysid.ingest import load_campaign

    if not SAMPLES.exists():
        pytest.fail(f"the sample run logs are expected at {SAMPLES} (shared/ beside the repository)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_campaign(SAMPLES)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def copy_sample(tmp_path):
    """copy_sample(name, fn) -> path of a mutated copy in tmp_path."""
    def make(name: str, fn=None, out: str | None = None) -> Path:
        return mutated(sample(name), tmp_path / (out or f"bad_{name}"), fn)
    return make


@pytest.fixture
def raw_copy(tmp_path):
    def make(name: str) -> Path:
        dst = tmp_path / name
        shutil.copyfile(sample(name), dst)
        return dst
    return make
