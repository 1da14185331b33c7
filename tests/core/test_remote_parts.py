"""The parts of ``batch --server`` that need no server: server lists, node definitions from /object_info and the
check of a prompt against them, the multipart upload body."""

from __future__ import annotations

import pytest

from comfyui_genesistex.headless import remote
from comfyui_genesistex.headless.errors import RunError
from comfyui_genesistex.headless.remote import http as remote_http
from comfyui_genesistex.headless.workflows import conversion

INFO = {
    "CheckpointLoaderSimple": {"input": {"required": {"ckpt_name": [["a.safetensors", "b.safetensors"], {}]}},
                               "output": ["MODEL", "CLIP", "VAE"], "output_name": ["MODEL", "CLIP", "VAE"],
                               "output_node": False, "category": "loaders"},
    "GTexExportGLB": {"input": {"required": {"mesh": ["GTEX_MESH", {}], "filename_prefix": ["STRING", {}]},
                                "optional": {"coverage": ["MASK", {}]}},
                      "output": ["STRING"], "output_node": True},
}


class TestServerList:
    def test_urls_from_flags_and_a_file(self, tmp_path):
        listing = tmp_path / "servers.txt"
        listing.write_text("# the GPU boxes\nhttp://gpu1:8188/\n\nhttps://gpu2.example:443  # behind a proxy\n")
        servers = remote.parse_servers(["http://127.0.0.1:8188"], str(listing), ["Authorization: Bearer x"])
        assert [s.url for s in servers] == ["http://127.0.0.1:8188", "http://gpu1:8188", "https://gpu2.example:443"]
        assert all(s.headers == {"Authorization": "Bearer x"} for s in servers)
        assert "Bearer" not in repr(servers[0])  # headers never show in a repr or a message

    def test_duplicates_and_bad_values_are_refused(self, tmp_path):
        with pytest.raises(RunError, match="given more than once"):
            remote.parse_servers(["http://a:1", "http://a:1/"], None, [])
        with pytest.raises(RunError, match="with http:// or https://"):
            remote.parse_servers(["gpu1:8188"], None, [])
        with pytest.raises(RunError, match="must look like 'Name: value'") as e:
            remote.parse_servers(["http://a:1"], None, ["s3cret"])
        assert "s3cret" not in str(e.value)
        with pytest.raises(RunError, match="file not found"):
            remote.parse_servers([], str(tmp_path / "nope.txt"), [])

    def test_a_server_that_is_not_there_is_down_not_a_traceback(self):
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]  # nothing listens there once the socket is closed
        with pytest.raises(remote.ServerDown, match=f"http://127.0.0.1:{port}: GET /object_info failed"):
            remote.Server(f"http://127.0.0.1:{port}", timeout=5).get_json("/object_info")


class TestPromptCheck:
    specs = conversion.specs_from_object_info(INFO)

    def test_specs_from_object_info(self):
        spec = self.specs["CheckpointLoaderSimple"]
        assert spec.input("ckpt_name").choices == ("a.safetensors", "b.safetensors")
        assert spec.outputs == (("MODEL", "MODEL"), ("CLIP", "CLIP"), ("VAE", "VAE"))
        assert self.specs["GTexExportGLB"].output_node and not self.specs["GTexExportGLB"].input("coverage").required

    def test_a_prompt_that_fits(self):
        prompt = {"1": {"class_type": "CheckpointLoaderSimple", "inputs": {"ckpt_name": "b.safetensors"}},
                  "2": {"class_type": "GTexExportGLB", "inputs": {"mesh": ["5", 0], "filename_prefix": "x"}}}
        assert conversion.check_prompt(prompt, self.specs) == []

    def test_what_does_not_fit_is_named(self):
        prompt = {"1": {"class_type": "CheckpointLoaderSimple", "inputs": {"ckpt_name": "c.safetensors"}},
                  "2": {"class_type": "GTexExportGLB", "inputs": {"mesh": ["5", 0], "fill_gutters": True}},
                  "3": {"class_type": "GTexNew", "inputs": {}}}
        problems = conversion.check_prompt(prompt, self.specs)
        assert "node 1 (CheckpointLoaderSimple): ckpt_name 'c.safetensors' is not one of its values " \
               "(a.safetensors, b.safetensors)" in problems
        assert "node 2 (GTexExportGLB): has no input 'fill_gutters' (another version of the node)" in problems
        assert "node 2 (GTexExportGLB): required input 'filename_prefix' is missing (another version of the node)" \
            in problems
        assert "node 3: node type 'GTexNew' is not installed" in problems


def test_multipart_body_carries_the_fields_and_the_file():
    body, ctype = remote_http.multipart({"subfolder": "3d/x", "type": "input"}, "image", "a b.obj", b"v 0 0 0\n")
    boundary = ctype.split("boundary=")[1]
    assert ctype.startswith("multipart/form-data; ")
    assert body.count(f"--{boundary}".encode()) == 4 and body.endswith(f"--{boundary}--\r\n".encode())
    assert b'name="subfolder"\r\n\r\n3d/x\r\n' in body and b'filename="a b.obj"' in body
    assert b"\r\n\r\nv 0 0 0\n\r\n" in body
