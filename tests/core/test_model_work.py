import pytest

from comfyui_genesistex.gtex_core.support import model_work as gwork


class TestModelWork:
    def test_add_and_sum(self):
        work = gwork.ModelWork()
        work.add(2, 64, 64, calls=20)  # one 512² view with CFG, 20 steps
        assert (work.calls, work.latent_pixels) == (20, 20 * 2 * 64 * 64)
        assert work.view_evaluations == 40
        total = work + gwork.ModelWork(1, 4096)
        assert (total.calls, total.latent_pixels) == (21, 41 * 4096)
        assert "21 model calls, 167,936 latent pixels (= 41.0 evaluations of a 512² view)" in total.describe()

    def test_negative_work_is_refused(self):
        with pytest.raises(ValueError, match="cannot be negative"):
            gwork.ModelWork().add(-1, 8, 8)


class TestDiffusionWork:
    def test_paper_stages(self):
        # the count: sampling 4 views x 20 steps x CFG = 160 view-evaluations, one call per step
        sampling = gwork.diffusion_work(4, 512, 512, 20, 7.5, batch=4)
        assert (sampling.calls, sampling.view_evaluations) == (20, 160)
        # one inpainting view on the paper canvas (512 x 1024): 4 view-evaluations per step
        assert gwork.diffusion_work(1, 512, 1024, 20, 7.5).view_evaluations == 80
        # img2img: the paper's 7 steps inside strength 0.35, 8 views, one call each
        i2i = gwork.diffusion_work(8, 512, 512, 7, 7.5)
        assert (i2i.calls, i2i.view_evaluations) == (56, 112)

    def test_cfg_one_skips_the_unconditional_half(self):
        assert gwork.guidance_batch(1.0) == 1 and gwork.guidance_batch(1.5) == 2
        assert gwork.diffusion_work(1, 512, 512, 4, 1.0).view_evaluations == 4

    def test_uneven_batches(self):
        work = gwork.diffusion_work(5, 64, 64, 3, 7.5, batch=2)  # 2 + 2 + 1 views per call
        assert work.calls == 9 and work.latent_pixels == 3 * 5 * 2 * 8 * 8
        with pytest.raises(ValueError, match="batch must be at least 1"):
            gwork.diffusion_work(1, 64, 64, 1, 7.5, batch=0)
