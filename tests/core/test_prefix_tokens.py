"""filename_prefix tokens, expanded like core save nodes, and names a file system cannot take."""

from __future__ import annotations

import datetime

import pytest

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core.diffusion import prefix_tokens as gtokens

NOW = datetime.datetime(2026, 3, 7, 9, 5, 4)


class TestExpandPrefix:
    @pytest.mark.parametrize(("prefix", "expected"), [
        ("GenesisTex/%date:yyyy-MM-dd%/cow", "GenesisTex/2026-03-07/cow"),
        ("%date:yyMMdd_hhmmss%", "260307_090504"),
        ("%date:d.M.yy h-m-s%", "7.3.26 9-5-4"),
        ("%date%", "20260307090504"),
        ("%year%-%month%-%day%_%hour%%minute%%second%", "2026-03-07_090504"),
        ("tex_%width%x%height%", "tex_2048x1024"),
        ("no tokens", "no tokens"),
        ("100% cotton", "100% cotton"),  # a lone % is text
    ])
    def test_tokens(self, prefix, expected):
        assert gtokens.expand_prefix(prefix, NOW, 2048, 1024) == expected

    def test_widget_values_by_node_name(self):
        prompt = {"3": {"class_type": "GTexTextureSpaceSampler", "inputs": {"seed": 42, "model": ["1", 0]}},
                  "7": {"class_type": "CLIPTextEncode", "inputs": {"text": "cow"}}}
        workflow = {"nodes": [{"id": 7, "properties": {"Node name for S&R": "Prompt"}}]}
        lookup = gtokens.prompt_widget_lookup(prompt, workflow)
        assert gtokens.expand_prefix("%GTexTextureSpaceSampler.seed%_%Prompt.text%", NOW, widget_value=lookup) \
            == "42_cow"
        with pytest.raises(gtokens.PrefixTokenError, match="no node named 'CLIPTextEncode'"):
            gtokens.expand_prefix("%CLIPTextEncode.text%", NOW, widget_value=lookup)  # renamed: found as Prompt
        with pytest.raises(gtokens.PrefixTokenError, match="widget 'model'"):
            gtokens.expand_prefix("%GTexTextureSpaceSampler.model%", NOW, widget_value=lookup)  # a link

    def test_widget_tokens_at_validation_check_the_form_only(self):
        assert gtokens.expand_prefix("a/%Any node.seed%", NOW) == "a/x"

    def test_unknown_token(self):
        with pytest.raises(gtokens.PrefixTokenError, match="unknown token %colour%"):
            gtokens.expand_prefix("%colour%", NOW)


class TestNamesTheFileSystemRefuses:
    @pytest.mark.parametrize("prefix", ["CON", "GenesisTex/nul.glb", "aux/mesh", "LPT1", "mesh.", "dir /mesh"])
    def test_reserved_names(self, prefix):
        with pytest.raises(gexport.ExportError, match="a name Windows cannot use"):
            gexport.validate_prefix(prefix)

    def test_too_long(self):
        with pytest.raises(gexport.ExportError, match="keep it to 200 bytes"):
            gexport.validate_prefix("GenesisTex/" + "é" * 101)  # 202 bytes
        with pytest.raises(gexport.ExportError, match="keep it to 255 bytes"):
            gexport.validate_prefix("d" * 256 + "/mesh")
        assert gexport.validate_prefix("GenesisTex/" + "m" * 200) == ("GenesisTex", "m" * 200)

    def test_a_path_longer_than_the_file_system_takes(self, tmp_path):
        # twenty 250-byte folders: each name passes, the path (5000+ bytes) does not; it used to fail with a raw
        # OSError (ENAMETOOLONG) after the whole pipeline, leaving the folders it had made
        prefix = "/".join(["d" * 250] * 20) + "/mesh"
        with pytest.raises(gexport.ExportError) as info:
            gexport.validate_prefix(prefix, str(tmp_path))
        text = str(info.value)
        assert text.startswith(f"filename_prefix is {len(prefix)} bytes long (21 names)")
        assert "at most 4095 bytes per path" in text and str(tmp_path) in text and "shorten the prefix" in text
        with pytest.raises(gexport.ExportError, match="at most 4095 bytes per path"):
            gexport.validate_prefix(prefix)  # without the output folder: the prefix alone
        assert list(tmp_path.iterdir()) == []

    def test_the_path_limit_counts_the_output_folder(self, tmp_path, monkeypatch):
        room = 150  # bytes of prefix the path limit leaves under tmp_path: the folder, '/', the counter, suffix, NUL
        path_max = len(str(tmp_path)) + 1 + room + len("_00001_.genesistex.json") + 1
        monkeypatch.setattr(gexport.files.os, "pathconf", lambda path, key: path_max if key == "PC_PATH_MAX" else 255)
        fits = "a/" + "m" * (room - 2)
        assert gexport.validate_prefix(fits, str(tmp_path)) == ("a", "m" * (room - 2))
        with pytest.raises(gexport.ExportError, match=rf"is {room + 1} bytes long \(2 names\).*at most "
                                                      rf"{path_max - 1} bytes per path: shorten the prefix to at "
                                                      rf"most {room} bytes"):
            gexport.validate_prefix(fits + "m", str(tmp_path))
        monkeypatch.setattr(gexport.files.os, "pathconf", lambda path, key: 143)  # e.g. eCryptfs names
        with pytest.raises(gexport.ExportError, match="take 143 per name: keep it to 143 bytes"):
            gexport.validate_prefix("d" * 144 + "/m", str(tmp_path))

    def test_ordinary_names_pass(self):
        assert gexport.validate_prefix("GenesisTex/console/connie") == ("GenesisTex/console", "connie")
