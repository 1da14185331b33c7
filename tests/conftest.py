"""Shared fixtures: the real meshes in ../shared/meshes (see its README for licences)."""

import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MESHES = os.path.join(os.path.dirname(REPO), "shared", "meshes")


@pytest.fixture(scope="session")
def meshes_dir():
    if not os.path.isdir(MESHES):
        pytest.fail(f"test meshes not found at {MESHES} (the project expects ../shared/meshes beside the repo)")
    return MESHES


@pytest.fixture(scope="session")
def mesh_path(meshes_dir):
    return lambda name: os.path.join(meshes_dir, name)
