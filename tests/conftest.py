"""Strict test setup: CPU, two host devices (for sharding tests), a seed per test."""

import os
import zlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# No test reads or writes the user's persistent compilation cache: the command line turns it on
# in-process, and two xdist workers sharing one cache folder crashed XLA (a segfault while
# compiling, in 2 of 4 full runs and in CI). Tests of the cache give it a folder explicitly.
os.environ["COADAPT_CACHE_DIR"] = "off"
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def key(request):
    """A PRNG key derived from the test's name: reproducible and distinct per test."""
    return jax.random.PRNGKey(_seed(request))


@pytest.fixture
def rng(request):
    return np.random.default_rng(_seed(request))


def _seed(request) -> int:
    """A seed from the test's id that is the same in every run (``hash`` is salted)."""
    return zlib.crc32(request.node.nodeid.encode()) % (2**31)


@pytest.fixture
def x64():
    """Run a test in float64."""
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)
