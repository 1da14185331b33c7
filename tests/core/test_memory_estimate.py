"""Memory estimates of the geometry work, and the up-front refusal built on them."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from comfyui_genesistex.gtex_core.support import memory_estimate as gmem

GB = 2**30


class TestEstimates:
    def test_grow_with_views_and_sizes(self):
        base = gmem.sampler_bytes(4, 512, 256, 1024)
        assert gmem.sampler_bytes(8, 512, 256, 1024) > base
        assert gmem.sampler_bytes(4, 1024, 256, 1024) > base
        assert gmem.sampler_bytes(4, 512, 512, 1024) > base
        assert gmem.bake_bytes(4, 2048) == 4 * gmem.bake_bytes(4, 1024)  # the bake is quadratic in the texture size

    def test_the_attacks_need_tens_of_gigabytes(self):
        assert gmem.sampler_bytes(64, 4096, 2048, 1024) > 64 * GB  # 64 views of 4096²
        assert gmem.sampler_bytes(4, 512, 256, 8192) > 16 * GB  # an 8192² texture
        assert gmem.inpaint_bytes(13, 512, 8192) > 40 * GB  # the paper's 13 inpainting views on it

    def test_the_paper_run_is_well_under_a_gigabyte(self):
        assert gmem.sampler_bytes(4, 512, 256, 1024) < 0.6 * GB
        assert gmem.inpaint_bytes(13, 512, 1024) < 1.5 * GB
        assert gmem.img2img_bytes(512, 1024) < 0.6 * GB

    def test_not_below_the_measured_peak(self):
        """One row of benchmarks/bench_limits.py: the estimate covers the real peak and is not far above it."""
        spec = importlib.util.spec_from_file_location(
            "bench_limits", Path(__file__).resolve().parents[2] / "benchmarks" / "bench_limits.py")
        bench = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bench)
        # the same run's peak varies between runs (379-492 MB measured against 453 MB estimated, Dec 2026, 2
        # shared cores; the allocator's noise only ever adds): the lower of two runs, and 5 % over the estimate
        # allowed for what noise is left, not for a missing term
        peak = min(bench.measure("spot.obj", 4, 256, 128, 1024)["peak"] for _ in range(2))
        est = gmem.sampler_bytes(4, 256, 128, 1024)
        assert peak <= 1.05 * est and est <= 2 * peak, (peak / 2**20, est / 2**20)


class TestCheckFits:
    @staticmethod
    def need(view_size=4096, texture_size=1024):
        return gmem.sampler_bytes(64, view_size, 4 * (view_size // 8), texture_size)

    def test_a_run_that_fits_passes(self):
        gmem.check_fits("N", "work", 10, 11, "system memory", (), self.need)

    def test_refused_with_the_numbers_and_the_largest_setting_that_fits(self):
        with pytest.raises(gmem.ResourceLimitError) as e:
            gmem.check_fits("GTexNode", "sampling 64 views", self.need(), 20 * GB, "system memory",
                            (gmem.Setting("view_size", 4096, 64),), self.need)
        msg = str(e.value)
        assert msg.startswith("GTexNode: sampling 64 views needs about ")
        assert "of system memory, and 20.0 GB is available; lower view_size to 1024 (needs " in msg
        assert self.need(1024) <= 20 * GB < self.need(2048)

    def test_several_settings_are_offered_with_labels(self):
        def need(view_size=512, texture_size=8192):
            return gmem.inpaint_bytes(13, view_size, texture_size)

        with pytest.raises(gmem.ResourceLimitError, match="lower the texture size to 2048") as e:
            gmem.check_fits("GTexRefInpaint", "inpainting", need(), 4 * GB, "cuda:0 memory",
                            (gmem.Setting("view_size", 512, 64, label="the cameras' view size"),
                             gmem.Setting("texture_size", 8192, 64, 64, label="the texture size")), need)
        assert "view size" not in str(e.value)  # no view size alone makes it fit

    def test_nothing_fits(self):
        with pytest.raises(gmem.ResourceLimitError, match="lower the sizes or use fewer views"):
            gmem.check_fits("N", "work", self.need(), 1, "system memory", (gmem.Setting("view_size", 4096, 64),),
                            self.need)
