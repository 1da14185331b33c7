"""A local Ray cluster for ``batch --ray``: two CPUs, two logical GPUs (so the workers' ``num_gpus=1`` schedules on
a machine without one), a small object store, no dashboard; started once for tests/cluster and stopped after them.
Without Ray the tests are skipped, unless ``GTEX_REQUIRE_RAY`` is set (CI: Ray is in the test extra)."""

from __future__ import annotations

import os

import pytest

from comfyui_genesistex.headless.engine import locate


@pytest.fixture(scope="package")
def ray_cluster():
    try:
        import ray
    except ImportError:
        if os.environ.get("GTEX_REQUIRE_RAY", "") not in ("", "0"):
            pytest.fail("ray is not installed (pip install -e '.[test]') and $GTEX_REQUIRE_RAY is set", pytrace=False)
        pytest.skip("ray is not installed")
    ray.init(num_cpus=2, num_gpus=2, object_store_memory=80 * 2**20, include_dashboard=False, log_to_driver=False,
             logging_level="WARNING")
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


@pytest.fixture(scope="package")
def comfy_path():
    return locate.find_comfyui_path()
