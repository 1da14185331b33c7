"""filename_prefix tokens, expanded like core save nodes, and names a file system cannot take."""

from __future__ import annotations

import datetime

import pytest

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import prefix_tokens as gtokens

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

    def test_ordinary_names_pass(self):
        assert gexport.validate_prefix("GenesisTex/console/connie") == ("GenesisTex/console", "connie")
