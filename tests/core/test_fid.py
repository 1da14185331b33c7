"""FID / KID on synthetic feature sets with known answers, and the FID Inception-V3 architecture and loading."""

import math

import pytest
import torch

from comfyui_genesistex.gtex_core.errors import GTexError
from comfyui_genesistex.gtex_core.evaluation import inception as ginc
from comfyui_genesistex.gtex_core.evaluation import metrics as gfid


def exact_gaussian_sample(mean, cov, n, seed=0):
    """n points whose sample mean and unbiased covariance are exactly ``mean`` and ``cov``."""
    d = mean.shape[0]
    z = torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    z = z - z.mean(0)
    c = z.T @ z / (n - 1)
    z = z @ torch.linalg.inv(torch.linalg.cholesky(c)).T  # whiten to identity covariance
    return z @ torch.linalg.cholesky(cov).T + mean


class TestFrechetDistance:
    def test_one_dimensional_closed_form(self):
        f64 = torch.float64
        a = exact_gaussian_sample(torch.tensor([1.0], dtype=f64), torch.tensor([[4.0]], dtype=f64), 50)
        b = exact_gaussian_sample(torch.tensor([-2.0], dtype=f64), torch.tensor([[1.0]], dtype=f64), 80, 1)
        # (mu_a - mu_b)² + (sigma_a - sigma_b)²
        assert gfid.fid(a, b) == pytest.approx(9.0 + 1.0, abs=1e-9)

    def test_non_commuting_covariances_2x2(self):
        ca = torch.tensor([[2.0, 0.8], [0.8, 1.0]], dtype=torch.float64)
        cb = torch.tensor([[1.0, -0.3], [-0.3, 0.5]], dtype=torch.float64)
        m = ca @ cb
        # for a 2x2 matrix with non-negative eigenvalues: tr sqrt(M) = sqrt(tr M + 2 sqrt(det M))
        tr_sqrt = math.sqrt(float(torch.trace(m)) + 2 * math.sqrt(float(torch.det(m))))
        assert gfid.trace_sqrt_product(ca, cb) == pytest.approx(tr_sqrt, rel=1e-10)
        mu = torch.tensor([0.5, -1.0], dtype=torch.float64)
        a = exact_gaussian_sample(mu, ca, 40)
        b = exact_gaussian_sample(torch.zeros(2, dtype=torch.float64), cb, 40, 3)
        expected = 1.25 + float(torch.trace(ca) + torch.trace(cb)) - 2 * tr_sqrt
        assert gfid.fid(a, b) == pytest.approx(expected, abs=1e-9)

    def test_identical_sets_and_symmetry(self):
        f = torch.randn(64, 16, generator=torch.Generator().manual_seed(0))
        g = torch.randn(70, 16, generator=torch.Generator().manual_seed(1)) * 1.5 + 0.2
        assert gfid.fid(f, f) == pytest.approx(0.0, abs=1e-8)
        assert gfid.fid(f, g) == pytest.approx(gfid.fid(g, f), rel=1e-9)
        assert gfid.fid(f, g) > 1.0

    def test_rank_deficient_covariance(self):
        # fewer samples than dimensions (the rule with 2048-D Inception features): finite and >= 0
        f = torch.randn(10, 64, generator=torch.Generator().manual_seed(0))
        g = torch.randn(12, 64, generator=torch.Generator().manual_seed(1)) + 1.0
        v = gfid.fid(f, g)
        assert math.isfinite(v) and v > 0

    @pytest.mark.parametrize("a,b,msg", [
        (torch.zeros(5, 3), torch.zeros(5, 4), "different dimensions: 3 vs 4"),
        (torch.zeros(1, 3), torch.zeros(5, 3), "features_a has 1 feature vectors"),
        (torch.zeros(5), torch.zeros(5, 3), r"features_a must be a \(N, D\) feature tensor, got \(5,\)"),
        (torch.full((4, 2), float("nan")), torch.zeros(4, 2), "NaN or infinite"),
    ])
    def test_bad_inputs(self, a, b, msg):
        with pytest.raises(gfid.MetricError, match=msg):
            gfid.fid(a, b)


def mmd2_reference(x, y):
    """Literal double loop of the unbiased MMD² with k(x, y) = (x·y / d + 1)³."""
    d = x.shape[1]
    k = lambda u, v: (float(u @ v) / d + 1.0) ** 3  # noqa: E731
    m, n = len(x), len(y)
    sxx = sum(k(x[i], x[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
    syy = sum(k(y[i], y[j]) for i in range(n) for j in range(n) if i != j) / (n * (n - 1))
    sxy = sum(k(x[i], y[j]) for i in range(m) for j in range(n)) / (m * n)
    return sxx + syy - 2 * sxy


class TestKID:
    def test_mmd_against_literal_loops(self):
        x = torch.randn(7, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        y = torch.randn(9, 5, generator=torch.Generator().manual_seed(1), dtype=torch.float64) + 0.3
        assert gfid.mmd2_unbiased(x, y) == pytest.approx(mmd2_reference(x, y), rel=1e-10)

    def test_single_full_subset_equals_mmd(self):
        x = torch.randn(12, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
        y = torch.randn(12, 4, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 2
        k = gfid.kid(x, y, subsets=1, subset_size=12)
        assert k.mean == pytest.approx(mmd2_reference(x, y), rel=1e-10) and k.std == 0.0

    def test_same_distribution_near_zero_shifted_positive(self):
        gen = torch.Generator().manual_seed(0)
        a, b = torch.randn(400, 8, generator=gen), torch.randn(400, 8, generator=gen)
        same = gfid.kid(a, b, subsets=20, subset_size=200)
        shifted = gfid.kid(a, b + 1.0, subsets=20, subset_size=200)
        assert abs(same.mean) < 3 * max(same.std, 1e-4)
        assert shifted.mean > 10 * abs(same.mean) and shifted.mean > 0.1
        assert gfid.kid(a, b, subsets=5, seed=1) == gfid.kid(a, b, subsets=5, seed=1)  # reproducible per seed

    def test_default_subset_size_fits_small_sets(self):
        # the paper's dataset size: 35 meshes x 5 views
        a = torch.randn(175, 8, generator=torch.Generator().manual_seed(0))
        b = torch.randn(175, 8, generator=torch.Generator().manual_seed(1))
        assert gfid.kid(a, b, subsets=3).subset_size == 175

    def test_subset_larger_than_set_is_an_error(self):
        with pytest.raises(gfid.MetricError, match="subset_size 50 is larger than the feature sets"):
            gfid.kid(torch.randn(20, 3), torch.randn(30, 3), subset_size=50)


torchvision = pytest.importorskip("torchvision")


@pytest.fixture(scope="module")
def model():
    return ginc.random_inception(seed=0)


class TestInception:
    def test_state_dict_matches_the_published_layout(self, model):
        """Same keys and shapes as torchvision's Inception3 with 1008 classes and no aux head: the layout of
        pt_inception-2015-12-05 (pytorch-fid, torchmetrics) and torch-fidelity's weights."""
        ref = torchvision.models.inception_v3(weights=None, aux_logits=False, init_weights=False, num_classes=1008)
        ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
        theirs = {k: tuple(v.shape) for k, v in ref.state_dict().items()}
        assert ours == theirs

    def test_shared_blocks_equal_torchvision_with_the_same_weights(self, model):
        ref = torchvision.models.inception_v3(weights=None, aux_logits=False, init_weights=False, num_classes=1008)
        ref.load_state_dict(model.state_dict())
        ref.eval()
        x = torch.randn(2, 288, 35, 35, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            assert torch.allclose(model.Mixed_6a(x), ref.Mixed_6a(x), atol=1e-5)  # identical blocks
            y = torch.randn(1, 768, 17, 17)
            assert torch.allclose(model.Mixed_7a(y), ref.Mixed_7a(y), atol=1e-5)
            s = torch.randn(1, 3, 64, 64)
            assert torch.allclose(model.Conv2d_1a_3x3(s), ref.Conv2d_1a_3x3(s), atol=1e-6)
            # the FID graph's pools exclude padding: the A block differs from torchvision only at the border
            z = torch.randn(1, 192, 35, 35)
            d = (model.Mixed_5b(z) - ref.Mixed_5b(z)).abs()
            assert float(d[..., 1:-1, 1:-1].max()) < 1e-5 and float(d.max()) > 1e-4

    def test_features_batch_and_resize(self, model):
        imgs = torch.rand(3, 64, 80, 3, generator=torch.Generator().manual_seed(0))
        f = ginc.extract_features(model, imgs, batch_size=2)
        assert f.shape == (3, 2048) and f.dtype == torch.float64 and bool(torch.isfinite(f).all())
        single = ginc.extract_features(model, imgs[1:2])
        assert torch.allclose(single, f[1:2], atol=1e-4)  # batching does not change a feature
        assert ginc.preprocess(imgs).shape == (3, 3, 299, 299)

    def test_random_network_fid_separates_image_sets(self, model):
        gen = torch.Generator().manual_seed(1)
        a, b = torch.rand(8, 48, 48, 3, generator=gen), torch.rand(8, 48, 48, 3, generator=gen)
        dark = b * 0.4
        fa, fb, fd = (ginc.extract_features(model, x) for x in (a, b, dark))
        assert float(fa.std(0).mean()) > 1e-3  # activations neither vanish nor explode
        assert gfid.fid(fa, fd) > 10 * gfid.fid(fa, fb)
        assert gfid.kid(fa, fd, subsets=10).mean > gfid.kid(fa, fb, subsets=10).mean

    def test_tf1_resize_golden_values(self):
        x = torch.arange(4, dtype=torch.float32).reshape(1, 1, 1, 4).expand(1, 1, 2, 4)
        out = ginc._resize_tf1(x, 8)  # output i samples input i * 4 / 8, clamped at the last pixel
        assert out[0, 0, 0].tolist() == pytest.approx([0, 0.5, 1, 1.5, 2, 2.5, 3, 3])

    def test_load_round_trip_and_errors(self, model, tmp_path, monkeypatch):
        path = tmp_path / ginc.WEIGHT_FILE_NAMES[0]
        torch.save(model.state_dict(), path)
        loaded = ginc.load_inception(str(path))
        img = torch.rand(1, 32, 32, 3)
        assert torch.allclose(ginc.extract_features(loaded, img), ginc.extract_features(model, img))
        monkeypatch.setenv(ginc.ENV_WEIGHTS, str(path))
        assert isinstance(ginc.load_inception(), ginc.FIDInceptionV3)
        monkeypatch.delenv(ginc.ENV_WEIGHTS)
        with pytest.raises(ginc.InceptionWeightsError, match="no Inception weights given.*pt_inception-2015-12-05"):
            ginc.load_inception()
        with pytest.raises(ginc.InceptionWeightsError, match="weights file not found: .*nothere.pth") as info:
            ginc.load_inception(str(tmp_path / "nothere.pth"))
        assert isinstance(info.value, GTexError) and isinstance(info.value, FileNotFoundError)
        wrong = tmp_path / "classifier.pth"
        tv = torchvision.models.inception_v3(weights=None, aux_logits=False, init_weights=False)  # 1000 classes
        torch.save(tv.state_dict(), wrong)
        expected = r"2 keys with other shapes \(e.g. fc.bias: file \(1000,\), expected \(1008,\)\)"
        with pytest.raises(ginc.InceptionWeightsError, match=expected):
            ginc.load_inception(str(wrong))
        junk = tmp_path / "junk.pth"
        junk.write_bytes(b"not a torch file")
        with pytest.raises(ginc.InceptionWeightsError, match="not a readable PyTorch weights file"):
            ginc.load_inception(str(junk))
