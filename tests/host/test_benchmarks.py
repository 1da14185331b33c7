"""The GPU benchmark's smoke run (tiny models on the CPU): one command, every stage timed, the table printed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_gpu_smoke(plugin_host, tmp_path):
    out = tmp_path / "rows.json"
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_gpu.py"), "--cpu", "--tiny",
                           "--comfyui", str(plugin_host.comfy_path), "--json", str(out), "--steps", "1"],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = {(w, m): v for w, m, v in json.loads(out.read_text())["rows"]}
    for stage in ("load models", "1 sampling", "2 inpainting", "3 img2img", "4 export", "whole workflow"):
        value = rows[("genesistex_paper_sd15", stage)]
        assert value.endswith(" s") and float(value[:-2]) >= 0
    assert "ms" in rows[("genesistex_paper_sd15", "our work per step")]
    assert "| genesistex_paper_sd15 | 1 sampling |" in proc.stdout and "peak RSS" in proc.stdout
