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


@pytest.mark.slow
def test_bench_gpu_compares_the_refinement_settings_in_both_orders(plugin_host, tmp_path):
    """--compare-refinement --repeat 2: both settings in both orders, the fastest of each in the table, every
    run's seconds in a row of their own, and the shipped settings' model work below the paper's."""
    out = tmp_path / "rows.json"
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_gpu.py"), "--cpu", "--tiny",
                           "--comfyui", str(plugin_host.comfy_path), "--json", str(out), "--compare-refinement",
                           "--repeat", "2"], capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = {m: v for _, m, v in json.loads(out.read_text())["rows"]}
    paper, shipped = (side.split(", ") for side in
                      rows["whole workflow: every run, paper / shipped settings (s, in run order)"].split(" / "))
    assert len(paper) == len(shipped) == 2
    best = rows["whole workflow: seconds, paper / shipped settings"].split(" s ")[0]
    assert best == f"{min(float(t) for t in paper):.1f} / {min(float(t) for t in shipped):.1f}"
    work = rows["whole workflow: model work, paper / shipped settings"]
    assert int(work.split("(")[1].split(" %")[0]) < 100
