"""Algorithm 1: the k-diffusion loop against a literal VP-form implementation, and oracle reconstruction."""

import math

import pytest
import torch

from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core.diffusion import align as galign
from comfyui_genesistex.gtex_core.diffusion import sampling as gs
from comfyui_genesistex.gtex_core.evaluation import oracle as gev
from comfyui_genesistex.gtex_core.render import cameras as gcam

sd_sigma = gev.sd15_sigma  # Stable Diffusion's scaled-linear schedule, sigma(t) interpolated in t


@pytest.fixture(scope="module")
def duck(mesh_path):
    return gloading.load_mesh(mesh_path("Duck.glb"))  # own UVs and the ground-truth texture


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


def identity_views(n: int, c: int, size: int) -> gs.LatentViews:
    """``n`` views whose renders and inverse renders are exact identities (each latent pixel is its own texel):
    Algorithm 1 with alignment off is then the plain sampler of its noise form."""
    centres = (torch.arange(size, dtype=torch.float32) + 0.5) / size * 2 - 1
    yy, xx = torch.meshgrid(centres, centres, indexing="ij")
    grid = torch.stack([xx, yy], dim=-1).expand(n, size, size, 2).contiguous()
    ones = torch.ones((n, 1, size, size))
    return gs.LatentViews(mask=ones, render_grid=grid, inverse_grid=grid, visible=ones.bool(), weights=ones / n,
                          covered=torch.ones((1, 1, size, size), dtype=torch.bool))


class TestFlowMatching:
    """Algorithm 1 for flow-matching models (x = (1 - sigma) x0 + sigma eps): the same DDIM step on the same VP
    path as the eps form, the host's Euler when alignment and the stochastic term are off."""

    def test_flow_and_eps_forms_follow_the_same_x0_path(self, duck_views):
        """A Gaussian prior's exact denoiser in each form; on matched schedules (the same alpha per step) the
        states are scalings of one another (x_flow = (1 - sigma) x_eps) and the x0 estimates are equal."""
        cams, views = duck_views
        steps = 8
        flow_sigmas = torch.cat([torch.linspace(0.95, 0.05, steps, dtype=torch.float64), torch.zeros(1)])
        eps_sigmas = flow_sigmas / (1 - flow_sigmas)
        shape = (len(cams), 3, 32, 32)
        noise = gs.SamplerNoise.generate(shape, steps, seed=5)
        c = galign.AlignSchedule().weights(steps)
        mean = torch.rand(shape, generator=torch.Generator().manual_seed(2))
        tau2 = 0.25  # the prior: x0 ~ N(mean, tau^2 I)

        def gaussian_denoiser(flow):
            def denoise(x, sigma):
                a, b = gs.noise_scales(sigma, flow)
                return mean + a * tau2 / (a * a * tau2 + b * b) * (x - a * mean)
            return denoise

        for eta in (0.0, 1.0):
            seen = {True: [], False: []}
            for flow, sig in ((True, flow_sigmas), (False, eps_sigmas)):
                out = gs.texture_space_sampling(gaussian_denoiser(flow), sig, views, noise, c, eta=eta, flow=flow,
                                                callback=lambda k, x, x0, s, f=flow: seen[f].append((x, x0)))
                seen[flow].append(out)
            for k, ((xf, x0f), (xe, x0e)) in enumerate(zip(seen[True][:-1], seen[False][:-1])):
                assert torch.allclose(xf, (1 - float(flow_sigmas[k])) * xe, atol=1e-4), (eta, k)
                assert torch.allclose(x0f, x0e, atol=1e-4), (eta, k)
            assert torch.allclose(seen[True][-1], seen[False][-1], atol=1e-4)

    def test_one_view_without_alignment_is_the_hosts_euler(self):
        """Deterministic (eta 0), one view, identity geometry: the flow form is the rectified-flow Euler sampler
        (k-diffusion's sample_euler on x = (1 - sigma) x0 + sigma eps), started from pure noise at sigma = 1."""
        steps, size = 6, 16
        views = identity_views(1, 4, size)
        shift = 3.0
        t = 1.0 - torch.arange(steps, dtype=torch.float64) / steps
        sigmas = torch.cat([shift * t / (1 + (shift - 1) * t), torch.zeros(1)])  # SD3's shifted schedule
        noise = gs.SamplerNoise.generate((1, 4, size, size), steps, seed=11)
        target = torch.rand((1, 4, size, size), generator=torch.Generator().manual_seed(4))

        def denoiser(x, sigma):  # any x-dependent model
            return 0.7 * target + 0.2 * torch.tanh(x) * (1 - sigma)

        ours = gs.texture_space_sampling(denoiser, sigmas, views, noise, torch.zeros(steps), eta=0.0, flow=True)
        x = noise.eps_init.clone()  # the host: noise_scaling at sigma = 1 is the noise itself
        for k in range(steps):
            s, s_next = float(sigmas[k]), float(sigmas[k + 1])
            denoised = denoiser(x, s)
            x = x + (x - denoised) / s * (s_next - s)
        assert torch.allclose(ours, denoised, atol=1e-5)
        assert torch.allclose(x, denoised, atol=1e-5)  # the last Euler step lands on the estimate

    def test_flow_sigmas_beyond_one_are_refused(self, duck_views):
        cams, views = duck_views
        noise = gs.SamplerNoise.generate((len(cams), 3, 32, 32), 2, seed=0)
        with pytest.raises(gs.SamplingError, match="flow-matching sigmas lie in"):
            gs.texture_space_sampling(lambda x, s: x, torch.tensor([5.0, 1.0, 0.0]), views, noise, torch.zeros(2),
                                      flow=True)
        with pytest.raises(gs.SamplingError, match="a flow-matching sigma lies in"):
            gs.NoiseSchedule("flow", None, 0.01, 14.6, flow=True)


def psnr(a, b, mask):
    return float(10 * torch.log10(1.0 / ((a - b)[mask] ** 2).mean()))


@pytest.fixture(scope="module")
def duck_512(duck):
    """The paper's sampling set at 512² views: 64² latents. "Identity VAE": latents are RGB at latent
    resolution (the 512² ground-truth rendering of Duck's texture, area-averaged to 64²)."""
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 512, 512)
    maps = grender.render_view_maps(duck, cams, duck.texture, background=0.5)
    gt_lat = torch.nn.functional.avg_pool2d(maps.color.permute(0, 3, 1, 2), 8)
    return cams, gt_lat


class TestOracle:
    # Measured here (README "Sampler measurements"): baking the ideal 64² latent renders gives 26.2 dB against
    # Duck's 512² texture on covered texels; the sampler with the ground-truth oracle gives the same 26.2 dB and
    # with a Gaussian-prior oracle (tau 0.1, input-dependent) 25.1 dB. The ceiling is the 64² view resolution
    # and R^-1 resampling; the floors below leave ~1 dB of margin.
    def test_ground_truth_oracle_reconstructs_texture(self, duck, duck_512):
        cams, gt_lat = duck_512
        views = gs.build_latent_views(duck, cams, 256, temperature=0.1)
        steps = 20
        sigmas = gs.linear_time_sigmas(sd_sigma, steps)
        noise = gs.SamplerNoise.generate(tuple(gt_lat.shape), steps, seed=0)
        for tau, floor in ((0.0, 25.2), (0.1, 24.2)):
            def oracle(x, sigma):
                return gt_lat + tau ** 2 / (tau ** 2 + sigma ** 2) * (x - gt_lat)

            x0 = gs.texture_space_sampling(oracle, sigmas, views, noise, galign.AlignSchedule().weights(steps))
            texture, coverage = grender.bake_views(duck, cams, x0.permute(0, 2, 3, 1), 512, 0.1)
            assert float(coverage.float().mean()) > 0.2
            assert psnr(texture, duck.texture, coverage) > floor, tau

    def test_latent_round_trip_at_default_size(self, duck, duck_512):
        """R(align(R^-1(x))) on the foreground: the resampling loss each step adds (30.8 dB measured)."""
        cams, gt_lat = duck_512
        views = gs.build_latent_views(duck, cams, 256, temperature=0.1)
        back = views.render(views.align(views.inverse(gt_lat), 0.5), gt_lat)
        fg = views.mask.bool().expand_as(gt_lat)
        assert psnr(back, gt_lat, fg) > 29.5


class TestDynamicAlignment:
    def test_alignment_lowers_cross_view_disagreement(self, mesh_path):
        """Inconsistent oracles (each view's target recoloured) over the paper's ablation views (0/15/35/45°)."""
        m = gloading.load_mesh(mesh_path("fuze.obj"))
        cams = gcam.make_camera_set([(0, 0), (0, 15), (0, 35), (0, 45)], 512, 512)
        maps = grender.render_view_maps(m, cams, m.texture, background=0.5)
        gt_lat = torch.nn.functional.avg_pool2d(maps.color.permute(0, 3, 1, 2), 8)
        gains = torch.tensor([[1.0, 1.0, 1.0], [0.6, 1.2, 1.0], [1.2, 0.7, 0.8], [0.8, 0.9, 1.3]])[:, :, None, None]
        targets = (gt_lat * gains).clamp(0, 1)
        views = gs.build_latent_views(m, cams, 256, temperature=0.1)
        steps = 20
        sigmas = gs.linear_time_sigmas(sd_sigma, steps)

        def oracle(x, sigma, tau=0.5):
            return targets + tau ** 2 / (tau ** 2 + sigma ** 2) * (x - targets)

        def disagreement(x0):
            z = views.inverse(x0)
            vis = views.visible.float()
            n = vis.sum(0)
            mean = (z * vis).sum(0) / n.clamp_min(1)
            var = (((z - mean) ** 2) * vis).sum(0) / n.clamp_min(1)
            return float(var[(n >= 2).expand_as(var)].mean().sqrt())

        result = {}
        for name, sched in (("c=0", galign.AlignSchedule("constant", high=0.0)),
                            ("c=0.5", galign.AlignSchedule("constant", high=0.5)),
                            ("c=1", galign.AlignSchedule("constant", high=1.0)),
                            ("default", galign.AlignSchedule())):
            noise = gs.SamplerNoise.generate(tuple(gt_lat.shape), steps, seed=0)
            x0 = gs.texture_space_sampling(oracle, sigmas, views, noise, sched.weights(steps))
            result[name] = disagreement(x0)
        # measured: c=0 0.159, c=0.5 0.094, c=1 0.083, default 0.106
        assert result["default"] < 0.8 * result["c=0"]
        assert result["c=1"] < result["c=0.5"] < result["c=0"]


class TestSchedule:
    def test_paper_shape(self):
        c = galign.AlignSchedule().weights(21)
        assert float(c[0]) == pytest.approx(0.1) and float(c[-1]) == pytest.approx(0.1)
        assert float(c[10]) == pytest.approx(0.9)
        assert float(c[3]) < float(c[6]) and float(c[17]) > float(c[19])  # rises early, falls late

    def test_constant_and_list(self):
        assert torch.equal(galign.AlignSchedule("constant", high=0.4).weights(5), torch.full((5,), 0.4,
                                                                                              dtype=torch.float64))
        lst = galign.AlignSchedule("list", values=(0.0, 1.0)).weights(5)
        assert torch.allclose(lst, torch.tensor([0, 0.25, 0.5, 0.75, 1.0], dtype=torch.float64))
        assert galign.AlignSchedule("list", values=(0.2, 0.3, 0.4)).weights(3).tolist() == [0.2, 0.3, 0.4]

    @pytest.mark.parametrize("kw,msg", [({"low": 1.5}, "low must lie"), ({"shape": "zigzag"}, "shape must be"),
                                        ({"rise_end": 0.8, "fall_start": 0.2}, "rise_end <= fall_start"),
                                        ({"shape": "list"}, "needs at least one value")])
    def test_bad(self, kw, msg):
        with pytest.raises(galign.ScheduleError, match=msg):
            galign.AlignSchedule(**kw).weights(10)

    def test_dynamic_align_hand_case(self):
        tex = torch.tensor([1.0, 3.0]).reshape(2, 1, 1, 1)
        vis = torch.tensor([True, True]).reshape(2, 1, 1, 1)
        w = torch.tensor([0.25, 0.75]).reshape(2, 1, 1, 1)
        out = galign.dynamic_align(tex, vis, w, 0.5)
        uni = 0.25 * 1 + 0.75 * 3
        assert torch.allclose(out.flatten(), torch.tensor([0.5 * uni + 0.5, 0.5 * uni + 1.5]))
        # a texel view 0 does not see takes the uniform texture
        out2 = galign.dynamic_align(tex, torch.tensor([False, True]).reshape(2, 1, 1, 1),
                                    torch.tensor([0.0, 1.0]).reshape(2, 1, 1, 1), 0.2)
        assert torch.allclose(out2.flatten(), torch.tensor([3.0, 3.0]))


class TestNoiseSchedule:
    """The schedule built from a model's noise levels (the nodes read them off the host's patched model_sampling)."""

    def sd_grid(self):
        betas = torch.linspace(0.00085 ** 0.5, 0.012 ** 0.5, 1000, dtype=torch.float64) ** 2
        a = torch.cumprod(1 - betas, 0)
        return ((1 - a) / a).sqrt()

    def test_trailing_integer_timesteps_on_the_grid(self):
        grid = self.sd_grid()
        s = gs.NoiseSchedule("sd", grid, float(grid[0]), float(grid[-1])).linear_time(4)
        idx = [int((grid - v).abs().argmin()) for v in s[:-1]]
        assert idx == [999, 749, 499, 249] and float(s[-1]) == 0.0
        assert torch.allclose(s[:-1], grid[idx])

    def test_short_grid_starts_at_its_sigma_max(self):
        grid = self.sd_grid()[torch.arange(19, 1000, 20)]  # an LCM-like 50-entry grid
        s = gs.NoiseSchedule("lcm", grid, float(grid[0]), float(grid[-1])).linear_time(8)
        assert float(s[0]) == float(grid[-1]) and bool((s[1:] < s[:-1]).all())
        with pytest.raises(gs.SamplingError, match="has 50 timesteps"):
            gs.NoiseSchedule("lcm", grid, float(grid[0]), float(grid[-1])).linear_time(51)

    def test_strength_is_the_fraction_of_the_schedule_re_noised(self):
        grid = self.sd_grid()
        sched = gs.NoiseSchedule("sd", grid, float(grid[0]), float(grid[-1]))
        s = sched.linear_time(4, strength=0.35)
        idx = [int((grid - v).abs().argmin()) for v in s[:-1]]
        assert idx == [349, 261, 174, 87] and float(s[-1]) == 0.0  # t = round(1000 * 0.35 * (1 - k / 4)) - 1
        assert torch.equal(sched.linear_time(4, strength=1.0), sched.linear_time(4))
        edm = gs.NoiseSchedule("edm", None, 0.002, 80.0)
        half = edm.linear_time(4, strength=0.5)
        assert float(half[0]) == pytest.approx(math.sqrt(80.0 * 0.002))  # halfway through log-sigma
        for bad in (0.0, 1.5, float("nan")):
            with pytest.raises(gs.SamplingError, match="strength"):
                sched.linear_time(4, strength=bad)

    def test_continuous_is_log_linear_from_sigma_max(self):
        s = gs.NoiseSchedule("edm", None, 0.002, 80.0).linear_time(5)
        assert float(s[0]) == pytest.approx(80.0) and float(s[-1]) == 0.0
        r = (s[1:-1] / s[:-2]).log()
        assert torch.allclose(r, r[0].expand_as(r))
        assert float(s[-2]) > 0.002

    @pytest.mark.parametrize("lo, hi", [(0.0, 1.0), (1.0, 1.0), (0.1, float("inf")), (float("nan"), 1.0)])
    def test_bad_ranges_are_refused(self, lo, hi):
        with pytest.raises(gs.SamplingError, match="sigma range"):
            gs.NoiseSchedule("bad", None, lo, hi)
