"""Shared fixtures: the real meshes in ../shared/meshes (see its README for licences)."""

import os
import re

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


#: What the exporter names its GLBs (a counter between underscores): only those are checked, not the damaged files
#: some tests write on purpose.
_EXPORTED_GLB = re.compile(r".*_\d{5,}_\.glb$")


@pytest.fixture(autouse=True)
def exported_glbs_are_valid(request):
    """Every GLB a test exports under its ``tmp_path`` is checked by the Khronos glTF Validator afterwards (0 errors,
    0 warnings). A test that writes invalid GLBs of that name on purpose is marked ``no_gltf_validation``."""
    if "tmp_path" not in request.fixturenames or request.node.get_closest_marker("no_gltf_validation"):
        yield
        return
    tmp = request.getfixturevalue("tmp_path")  # requested here, so it is torn down after this check
    yield
    found = [p for p in tmp.rglob("*.glb") if _EXPORTED_GLB.match(p.name) and not p.is_symlink()]
    if found:
        import gltf_clients

        if gltf_clients.validator_available() or gltf_clients._required():
            gltf_clients.assert_valid(*found)
