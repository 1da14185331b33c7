"""Staging a command-line mesh into ComfyUI's input folder: the files it names come along, but only from its own
folder tree (the input folder is served and listed by the server)."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import trimesh

from comfyui_genesistex.headless import staging


def _tree(tmp_path: Path) -> tuple[Path, Path]:
    src, secret = tmp_path / "project" / "meshes", tmp_path / "secret"
    (src / "tex").mkdir(parents=True)
    secret.mkdir()
    (secret / "other.mtl").write_text("newmtl x\nmap_Kd key.png\n")
    (secret / "key.png").write_bytes(b"private")
    (src / "tex" / "a.png").write_bytes(b"png")
    (src / "tex" / "link.png").symlink_to(secret / "key.png")
    (src / "mesh.mtl").write_text("newmtl m\nmap_Kd tex/a.png\nmap_Ka ../../secret/key.png\n"
                                  f"map_Ks {secret / 'key.png'}\nmap_bump -bm 1 tex/link.png\n")
    (src / "mesh.obj").write_text(f"mtllib mesh.mtl\nmtllib ../../secret/other.mtl\nmtllib {secret / 'other.mtl'}\n"
                                  "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return src, secret


def _staged(host, rel: str) -> set[str]:
    folder = (Path(host.input_dir) / rel).parent
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


class TestContainment:
    def test_only_files_inside_the_mesh_folder_are_copied(self, tmp_path, caplog):
        src, _ = _tree(tmp_path)
        host = SimpleNamespace(input_dir=tmp_path / "ComfyUI" / "input")
        with caplog.at_level(logging.WARNING, logger="genesistex"):
            rel = staging.stage_mesh(host, src / "mesh.obj")
        assert rel.startswith(staging.STAGED_MESHES + "/") and rel.endswith("/mesh.obj")
        assert _staged(host, rel) == {"mesh.obj", "mesh.mtl", "tex/a.png"}
        skipped = caplog.text
        for name in ("../../secret/other.mtl", "../../secret/key.png", "tex/link.png", "other.mtl", "key.png"):
            assert name in skipped
        assert "outside the mesh's folder" in skipped
        # nothing private reached the input folder
        assert not any(p.read_bytes() == b"private" for p in Path(host.input_dir).rglob("*") if p.is_file())

    def test_the_source_is_untouched_and_staging_twice_reuses_the_copy(self, tmp_path):
        src, _ = _tree(tmp_path)
        before = {p: p.read_bytes() for p in src.rglob("*") if p.is_file()}
        host = SimpleNamespace(input_dir=tmp_path / "input")
        assert staging.stage_mesh(host, src / "mesh.obj") == staging.stage_mesh(host, src / "mesh.obj")
        assert {p: p.read_bytes() for p in src.rglob("*") if p.is_file()} == before


class TestGltf:
    def test_external_buffers_and_images_come_along(self, tmp_path, caplog):
        src = tmp_path / "src"
        src.mkdir()
        box = trimesh.creation.box()
        for name, data in box.export(file_type="gltf").items():
            (src / name).write_bytes(data)
        gltf = next(src.glob("*.gltf"))
        host = SimpleNamespace(input_dir=tmp_path / "input")
        rel = staging.stage_mesh(host, gltf)
        staged = Path(host.input_dir) / rel
        assert {p.suffix for p in staged.parent.iterdir()} == {".gltf", ".bin"}
        loaded = trimesh.load(staged, force="mesh")  # used to fail: FileNotFoundError for the .bin
        assert len(loaded.faces) == len(box.faces)

    def test_uris_outside_are_skipped(self, tmp_path, caplog):
        src = tmp_path / "src"
        src.mkdir()
        (tmp_path / "outside.png").write_bytes(b"private")
        (src / "tex a.png").write_bytes(b"png")
        (src / "m.gltf").write_text('{"asset": {"version": "2.0"}, "buffers": [{"uri": "data:,"}], '
                                    '"images": [{"uri": "tex%20a.png"}, {"uri": "../outside.png"}]}')
        host = SimpleNamespace(input_dir=tmp_path / "input")
        with caplog.at_level(logging.WARNING, logger="genesistex"):
            rel = staging.stage_mesh(host, src / "m.gltf")
        assert _staged(host, rel) == {"m.gltf", "tex a.png"}
        assert "../outside.png" in caplog.text
