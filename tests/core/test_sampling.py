"""Algorithm 1: the k-diffusion loop against a literal VP-form implementation, and oracle reconstruction."""

import math

import pytest
import torch

from comfyui_genesistex.gtex_core import align as galign
from comfyui_genesistex.gtex_core import cameras as gcam
from comfyui_genesistex.gtex_core import mesh as gmesh
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import sampling as gs


def sd_sigma(t):
    """Stable Diffusion's scaled-linear schedule, sigma(t) interpolated in t."""
    betas = torch.linspace(0.00085 ** 0.5, 0.012 ** 0.5, 1000, dtype=torch.float64) ** 2
    ac = torch.cumprod(1 - betas, 0)
    sig = ((1 - ac) / ac).sqrt()
    t = torch.as_tensor(t, dtype=torch.float64)
    lo = t.floor().long().clamp(0, 999)
    hi = (lo + 1).clamp(max=999)
    w = t - lo
    return (sig[lo].log() * (1 - w) + sig[hi].log() * w).exp()


@pytest.fixture(scope="module")
def duck(mesh_path):
    return gmesh.load_mesh(mesh_path("Duck.glb"))  # own UVs and the ground-truth texture


@pytest.fixture(scope="module")
def duck_views(duck):
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 256, 256)
    return cams, gs.build_latent_views(duck, cams, 64, temperature=0.1)


def vp_algorithm1(eps_model, sigmas, views, noise, c, eta):
    """Algorithm 1 as printed (VP form: z, alpha_i, sigma_i), using the same R / R^-1 / alignment operators."""
    alphas = [1.0 / (1.0 + float(s) ** 2) for s in sigmas[:-1]]
    alphas.append(1.0 / (1.0 + float(sigmas[-1]) ** 2))
    K = len(sigmas) - 1
    M = views.mask
    z_tex = None
    z_bg = noise.background
    eps_hat = noise.eps_init
    sigma_next = 0.0  # sigma_{T+1}
    z0 = None
    for k in range(K):  # i = T .. 1
        a_i = alphas[k]
        if z_tex is None:
            rendered = torch.zeros_like(z_bg)
        else:
            rendered = views.render(z_tex, z0)
        z_img = M * (math.sqrt(a_i) * rendered + math.sqrt(max(1 - a_i - sigma_next ** 2, 0.0)) * eps_hat) \
            + (1 - M) * z_bg + sigma_next * (noise.steps[k] if k > 0 else 0.0)
        eps_hat = eps_model(z_img, k)
        z0 = (z_img - math.sqrt(1 - a_i) * eps_hat) / math.sqrt(a_i)
        z_tex = views.align(views.inverse(z0), float(c[k]))
        a_prev = alphas[k + 1]  # alpha_{i-1}
        sigma_i = eta * math.sqrt((1 - a_prev) / (1 - a_i)) * math.sqrt(1 - a_i / a_prev) if a_prev < 1 else 0.0
        z_bg = math.sqrt(a_prev) * z0 + math.sqrt(max(1 - a_prev - sigma_i ** 2, 0.0)) * eps_hat
        sigma_next = sigma_i
    return z0


class TestExactness:
    def test_k_diffusion_loop_equals_vp_algorithm(self, duck_views):
        cams, views = duck_views
        steps = 12
        sigmas = gs.linear_time_sigmas(sd_sigma, steps)
        shape = (len(cams), 3, 32, 32)
        noise = gs.SamplerNoise.generate(shape, steps, seed=3)
        c = galign.AlignSchedule().weights(steps)
        target = torch.rand(shape, generator=torch.Generator().manual_seed(1))

        def denoiser(x, sigma):  # any x-dependent analytic denoiser
            return target + 0.3 / (0.3 + sigma ** 2) * (x - target) + 0.05 * torch.tanh(x)

        def eps_model(z, k):  # the same network seen in VP form
            s = float(sigmas[k])
            a = 1 / (1 + s * s)
            x = z / math.sqrt(a)
            return (x - denoiser(x, s)) / s

        for eta in (1.0, 0.0, 0.5):
            ours = gs.texture_space_sampling(denoiser, sigmas, views, noise, c, eta=eta)
            ref = vp_algorithm1(eps_model, sigmas, views, noise, c, eta)
            assert torch.allclose(ours, ref, atol=1e-4), (eta, float((ours - ref).abs().max()))

    def test_first_step_is_pure_noise_with_the_right_scale(self, duck_views):
        cams, views = duck_views
        sigmas = gs.linear_time_sigmas(sd_sigma, 4)
        noise = gs.SamplerNoise.generate((len(cams), 3, 32, 32), 4, seed=0)
        seen = []
        gs.texture_space_sampling(lambda x, s: (seen.append((x.clone(), s)), torch.zeros_like(x))[1], sigmas,
                                  views, noise, torch.zeros(4))
        x0, s0 = seen[0]
        m = views.mask.bool().expand_as(x0)
        assert s0 == pytest.approx(float(sd_sigma(999.0)), rel=1e-6)
        # foreground sigma * eps, background z_bg * sqrt(1 + sigma^2): both have std ~ sigma for large sigma
        assert float(x0[m].std()) == pytest.approx(s0, rel=0.05)
        assert float(x0[~m].std()) == pytest.approx(math.sqrt(1 + s0 ** 2), rel=0.05)

    def test_linear_time_schedule(self):
        s = gs.linear_time_sigmas(sd_sigma, 20)
        assert s.shape == (21,) and float(s[-1]) == 0.0
        assert float(s[0]) == pytest.approx(float(sd_sigma(999.0)))
        assert float(s[1]) == pytest.approx(float(sd_sigma(999.0 * 19 / 20)))
        assert bool((s[:-1][1:] < s[:-1][:-1]).all())

    def test_ddim_sigma_matches_paper_formula(self):
        a_i, a_prev = 0.3, 0.6  # alpha_i (noisier), alpha_{i-1}
        expected = math.sqrt((1 - a_prev) / (1 - a_i)) * math.sqrt(1 - a_i / a_prev)
        assert gs.ddim_sigma(a_i, a_prev, 1.0) == pytest.approx(expected)
        assert gs.ddim_sigma(a_i, a_prev, 0.0) == 0.0

    def test_bad_inputs(self, duck_views):
        cams, views = duck_views
        sigmas = gs.linear_time_sigmas(sd_sigma, 3)
        noise = gs.SamplerNoise.generate((len(cams), 3, 32, 32), 3, seed=0)
        with pytest.raises(gs.SamplingError, match="align_weights has 2 values for 3 steps"):
            gs.texture_space_sampling(lambda x, s: x, sigmas, views, noise, torch.zeros(2))
        wrong = gs.SamplerNoise.generate((2, 3, 32, 32), 3, seed=0)
        with pytest.raises(gs.SamplingError, match="noise is for 2 views, the cameras have 4"):
            gs.texture_space_sampling(lambda x, s: x, sigmas, views, wrong, torch.zeros(3))
        with pytest.raises(gs.SamplingError, match="steps must be >= 1"):
            gs.linear_time_sigmas(sd_sigma, 0)
