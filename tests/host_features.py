"""Skipping a test for a feature its host lacks, only where the host is older than today's.

On today's host (v0.3.75, what CI runs every test on) a missing model class, route or dialog is a failure: CI must
test every feature there, so nothing may skip quietly. On older hosts (the March 2024 engine) it is a skip that
names the feature and the host.
"""

from __future__ import annotations

import pytest

from comfyui_genesistex.headless.engine import host_api


def is_todays_host(version: str) -> bool:
    release = host_api.version_tuple(version)
    return release is not None and release >= host_api.NEWEST_TESTED


def feature_missing(version: str, what: str) -> None:
    """Skip (an older host) or fail (today's host) a test because ``version`` has no ``what``."""
    if is_todays_host(version):
        pytest.fail(f"{version} has no {what}, which today's host must have: this test may not skip here",
                    pytrace=False)
    pytest.skip(f"{version} has no {what} (today's host, v0.3.75, runs this test)")
