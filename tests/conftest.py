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


@pytest.fixture
def items_csv(tmp_path, mesh_path):
    """A batch's CSV of four items: two OBJ meshes (fuze with its MTL and texture, ico4uv with its MTL), two prompts
    each, in tmp_path/meshes."""
    import shutil

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for name in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg", "ico4uv.obj", "ico4uv.mtl"):
        shutil.copy(mesh_path(name), meshes / name)
    table = tmp_path / "items.csv"
    rows = [f"meshes/{m},{p} {m.split('.')[0]},{k}" for k, (m, p) in enumerate(
        (m, p) for m in ("fuze.obj", "ico4uv.obj") for p in ("a red", "a blue"))]
    table.write_text("mesh,prompt,seed\n" + "\n".join(rows) + "\n")
    return table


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
