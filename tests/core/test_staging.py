"""Staging a command-line mesh into ComfyUI's input folder: the files it names come along, but only from its own
folder tree (the input folder is served and listed by the server)."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import pytest
import trimesh

from comfyui_genesistex.headless.runs import staging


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


class TestTextureNames:
    """map_Kd names read the way the readers read them: trimesh takes the whole rest of the line, Blender and the
    MTL specification skip the leading options (each with its values) and take the rest, spaces included."""

    @pytest.mark.parametrize(("statement", "name"), [
        ("map_Kd my mesh -x_00001_.png", "my mesh -x_00001_.png"),  # used to stage "-x_00001_.png" (missing)
        ("map_Kd -s 1 1 1 -bm 0.5 tex/a b.png", "tex/a b.png"),  # used to stage "b.png"
        ("map_Kd -clamp on -o 0.5 0.5 -lead.png", "-lead.png"),
        ("map_Kd -x.png", "-x.png"),  # not an option: trimesh loads that file
    ])
    def test_the_named_texture_is_staged(self, tmp_path, statement, name):
        src = tmp_path / "src"
        (src / "tex").mkdir(parents=True)
        (src / name).write_bytes(b"png")
        (src / "m.mtl").write_text(f"newmtl m\n{statement}\n")
        (src / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        host = SimpleNamespace(input_dir=tmp_path / "input")
        assert _staged(host, staging.stage_mesh(host, src / "m.obj")) == {"m.obj", "m.mtl", name}

    @pytest.mark.parametrize(("argument", "names"), [
        ("a.png", ["a.png"]),
        ("  my mesh -x.png ", ["my mesh -x.png"]),
        ("-bm 1 tex/link.png", ["-bm 1 tex/link.png", "tex/link.png"]),
        ("-s 1 2 x.png", ["-s 1 2 x.png", "x.png"]),
        ("-s x.png", ["-s x.png"]),  # -s without its number is no option
        ("-o 1 2", ["-o 1 2"]),
        ("", []),
    ])
    def test_texture_map_names(self, argument, names):
        from comfyui_genesistex.gtex_core.loading.files import texture_map_names

        assert texture_map_names(argument) == names

    def test_an_exported_obj_named_with_a_dash_is_staged_whole(self, tmp_path, mesh_path):
        from comfyui_genesistex.gtex_core import export as gexport
        from comfyui_genesistex.gtex_core import loading as gloading

        fuze = gloading.load_mesh(mesh_path("fuze.obj"))
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path / "out"), "my mesh -x", ("obj",))
        host = SimpleNamespace(input_dir=tmp_path / "input")
        rel = staging.stage_mesh(host, res.paths[0])
        assert _staged(host, rel) == {"my mesh -x_00001_.obj", "my_mesh_-x_00001_.mtl", "my_mesh_-x_00001_.png"}
        staged = gloading.load_mesh(str(Path(host.input_dir) / rel))
        assert staged.texture is not None and staged.texture.shape == fuze.texture.shape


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
