"""Peer test: our EWA projection against gsplat 1.5.3's pure-PyTorch reference on the CPU.

gsplat's `gsplat.cuda._torch_impl._fully_fused_projection` is the reference; the conventions it
follows (and where its CUDA kernels differ from it) are listed in docs/gsplat_conventions.md.
The scenes are small and random: varied scales (tiny to huge, needles), Gaussians behind the
camera, in the band between gsplat's near plane (0.01) and INRIA's (0.2), off-screen and on the
image border, non-square images, off-centre principal points.

The GSPLAT preset follows gsplat 1.5.3's rules (per-axis 3.33-sigma radii, its off-image
culling and tile rectangles), so any difference from the reference fails.

Skipped when torch or gsplat is not installed (CPU install: `pip install torch` then
`pip install --no-deps gsplat==1.5.3`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gsplat")
gs_impl = pytest.importorskip("gsplat.cuda._torch_impl")

from extrinsplat.io.cameras import Camera  # noqa: E402
from extrinsplat.io.gaussians import Gaussians  # noqa: E402
from extrinsplat.raster import GSPLAT, INRIA, project  # noqa: E402

ALPHA_MIN = 1.0 / 255.0
EPS2D = 0.3

# (seed, width, height, centred principal point)
SCENES = [
    (0, 157, 93, False),
    (1, 96, 160, False),
    (2, 200, 120, True),
    (3, 64, 48, True),
]
SCENE_IDS = [f"s{s}-{w}x{h}-{'centred' if c else 'offcentre'}" for s, w, h, c in SCENES]


# --------------------------------------------------------------------------------------------
# scenes


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _camera(rng, width, height, centred) -> Camera:
    fx = width * rng.uniform(0.7, 1.4)
    fy = fx * rng.uniform(0.85, 1.15)
    if centred:
        cx, cy = width / 2.0, height / 2.0
    else:
        cx, cy = width * rng.uniform(0.3, 0.7), height * rng.uniform(0.3, 0.7)
    R = _rotation(rng)
    centre = rng.normal(size=3) * 2.0
    viewmat = np.eye(4)
    viewmat[:3, :3] = R
    viewmat[:3, 3] = -R @ centre
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Camera(viewmat, K, width, height, name="peer")


def _scene(rng, cam: Camera, n: int = 400, inner: bool = False) -> Gaussians:
    """Random Gaussians placed in camera space, then moved to world space.

    inner=True keeps every projected mean strictly inside the image, so that no Gaussian can be
    culled as off-image whatever its radius: only the depth (and det) rules act.
    """
    W, H = cam.width, cam.height
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    kind = rng.integers(0, 5, size=n)
    if inner:
        kind = np.where(kind == 1, 0, kind)  # no off-screen group
        kind = np.where(kind == 4, 0, kind)  # no border group
    z = np.empty(n)
    u = np.empty(n)
    v = np.empty(n)
    for i, k in enumerate(kind):
        if k == 0:  # in view
            z[i] = rng.uniform(0.3, 25.0)
            u[i], v[i] = rng.uniform(1, W - 1), rng.uniform(1, H - 1)
        elif k == 1:  # off-screen, up to far outside the Jacobian clamp window
            z[i] = rng.uniform(0.3, 25.0)
            u[i] = rng.choice([-1, 1]) * rng.uniform(1.0, 3.0) * W + W / 2
            v[i] = rng.uniform(-2 * H, 3 * H)
        elif k == 2:  # behind the camera
            z[i] = rng.uniform(-5.0, -1e-3)
            u[i], v[i] = rng.uniform(-W, 2 * W), rng.uniform(-H, 2 * H)
        elif k == 3:  # near band: around gsplat's 0.01 and INRIA's 0.2
            z[i] = rng.choice([rng.uniform(0.002, 0.02), rng.uniform(0.02, 0.4)])
            u[i], v[i] = rng.uniform(1, W - 1), rng.uniform(1, H - 1)
        else:  # around the image border
            z[i] = rng.uniform(0.3, 25.0)
            u[i] = rng.choice([rng.uniform(-25, 3), rng.uniform(W - 3, W + 25), rng.uniform(0, W)])
            v[i] = rng.choice([rng.uniform(-25, 3), rng.uniform(H - 3, H + 25)])
    if inner:
        u = np.clip(u, 1, W - 1)
        v = np.clip(v, 1, H - 1)
    pc = np.stack([(u - cx) / fx * np.abs(z), (v - cy) / fy * np.abs(z), z], axis=1)
    R, t = cam.R, cam.t
    means = (pc - t) @ R  # R^T (pc - t), row-wise

    log_s = rng.uniform(-4.0, 1.0, size=(n, 3))
    needles = rng.random(n) < 0.15
    log_s[needles] = np.array([-4.0, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, size=(needles.sum(), 3))
    huge = rng.random(n) < 0.05
    log_s[huge] = rng.uniform(1.0, 2.0, size=(huge.sum(), 3))
    scales = 10.0**log_s
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    opacities = rng.uniform(0.002, 0.999, size=n)
    sh = rng.normal(scale=0.3, size=(n, 16, 3))
    return Gaussians(means, quats, scales, opacities, sh)


def _case(seed, width, height, centred, inner=False):
    rng = np.random.default_rng(1000 + seed)
    cam = _camera(rng, width, height, centred)
    return _scene(rng, cam, inner=inner), cam


# --------------------------------------------------------------------------------------------
# gsplat reference


def _gsplat(g: Gaussians, cam: Camera, near: float, far: float, dtype=torch.float64) -> dict:
    """gsplat's pure-PyTorch projection of g into cam, as float64 NumPy arrays."""
    means = torch.tensor(g.means, dtype=dtype)
    quats = torch.tensor(g.quats, dtype=dtype)
    scales = torch.tensor(g.scales, dtype=dtype)
    covars, _ = gs_impl._quat_scale_to_covar_preci(quats, scales, compute_preci=False)
    viewmats = torch.tensor(cam.viewmat, dtype=dtype)[None]
    Ks = torch.tensor(cam.K, dtype=dtype)[None]
    W, H = cam.width, cam.height
    radii, means2d, depths, conics, _ = gs_impl._fully_fused_projection(
        means, covars, viewmats, Ks, W, H, eps2d=EPS2D, near_plane=near, far_plane=far
    )
    # The 2D covariance is not returned: the same steps gsplat takes, up to the blur.
    means_c, covars_c = gs_impl._world_to_cam(means, covars, viewmats)
    _, cov2d = gs_impl._persp_proj(means_c, covars_c, Ks, W, H)
    cov2d = cov2d + EPS2D * torch.eye(2, dtype=dtype)
    # Colour as gsplat.rasterization() makes it from SH: SH(dir) + 0.5, clamped at 0.
    campos = torch.inverse(viewmats)[0, :3, 3]
    sh = torch.tensor(g.sh, dtype=dtype)
    colors = gs_impl._spherical_harmonics(g.sh_degree, means - campos, sh)
    colors = torch.clamp_min(colors + 0.5, 0.0)

    def np64(x):
        return x.detach().to(torch.float64).numpy()

    c = np64(cov2d[0])
    return {
        "radii": radii[0].numpy().astype(np.int64),
        "means2d": np64(means2d[0]),
        "depths": np64(depths[0]),
        "conics": np64(conics[0]),
        "cov2d": np.stack([c[:, 0, 0], 0.5 * (c[:, 0, 1] + c[:, 1, 0]), c[:, 1, 1]], axis=1),
        "means_c": np64(means_c[0]),
        "colors": np64(colors),
        "visible": (radii[0] > 0).all(dim=-1).numpy(),
    }


def _project(g, cam, settings):
    p = project(g, cam, settings=settings)
    n = len(g)
    assert p.depths.shape == (n,) and p.means2d.shape == (n, 2) and p.radii.shape == (n, 2)
    assert p.conics.shape == (n, 3) and p.cov2d.shape == (n, 3) and p.colors.shape == (n, 3)
    return p


def _row_close(ours, ref, rtol, cov_ref=None, eps=0.0):
    """Per-row relative error against the row's largest magnitude (entries can be ~0).

    With cov_ref, the tolerance grows with the footprint's conditioning
    kappa = trace^2 / (4 det) >= 1: the inverse of a needle-like 2D covariance loses
    kappa * (input precision) relative digits whoever computes it (inputs are float32).
    """
    ours = np.asarray(ours, np.float64)
    scale = np.maximum(np.abs(ref).max(axis=1, keepdims=True), 1e-30)
    tol = np.full((len(ref), 1), float(rtol))
    if cov_ref is not None:
        a, b, c = cov_ref[:, 0], cov_ref[:, 1], cov_ref[:, 2]
        kappa = (a + c) ** 2 / (4.0 * (a * c - b * b))
        tol = tol + eps * kappa[:, None]
    return np.abs(ours - ref) <= tol * scale


def _ceil_ambiguous(x, tol=1e-4):
    """ceil(x) can flip between float32 and float64 evaluations when x is this close to an integer."""
    return np.abs(x - np.round(x)) <= tol * np.maximum(1.0, np.abs(x))


# Depth and pixel-position tolerances (rtol, atol in pixels) per reference precision: float64 is
# the reference proper; a float32 gsplat run agrees as well as float32 allows (depths near 0
# lose digits to the cancellation with the camera translation).
MEANS_TOL = {torch.float64: (1e-6, 1e-4), torch.float32: (3e-4, 2e-2)}


# --------------------------------------------------------------------------------------------
# GSPLAT preset against gsplat


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_depths_and_means2d(case, dtype):
    g, cam = _case(*case)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far, dtype)
    rtol, atol = MEANS_TOL[dtype]
    scale = np.abs(ref["means_c"]).max()
    # Depth is written for every Gaussian (culled ones too).
    np.testing.assert_allclose(ours.depths, ref["depths"], rtol=rtol, atol=rtol * scale)
    both = (ours.radii[:, 0] > 0) & ref["visible"]
    assert both.sum() > 50
    np.testing.assert_allclose(ours.means2d[both], ref["means2d"][both], rtol=rtol, atol=atol)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_cov2d_and_conics(case, dtype):
    g, cam = _case(*case)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far, dtype)
    both = (ours.radii[:, 0] > 0) & ref["visible"]
    assert both.sum() > 50
    ref64 = ref if dtype == torch.float64 else _gsplat(g, cam, GSPLAT.near, GSPLAT.far)
    rtol, eps = (1e-5, 2e-6) if dtype == torch.float64 else (1e-3, 1e-4)
    ok_cov = _row_close(ours.cov2d[both], ref["cov2d"][both], rtol / 3)
    assert ok_cov.all(), f"cov2d differs for Gaussians {np.flatnonzero(both)[~ok_cov.all(1)][:10]}"
    ok_con = _row_close(ours.conics[both], ref["conics"][both], rtol, ref64["cov2d"][both], eps)
    assert ok_con.all(), f"conics differ for Gaussians {np.flatnonzero(both)[~ok_con.all(1)][:10]}"


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_colors(case):
    g, cam = _case(*case)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far)
    both = (ours.radii[:, 0] > 0) & ref["visible"]
    np.testing.assert_allclose(ours.colors[both], ref["colors"][both], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(ours.opacities, g.opacities)


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_depth_culling(case):
    """Means inside the image: only near/far (and det) can cull, so the masks must be equal."""
    g, cam = _case(*case, inner=True)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far)
    z = ref["depths"]
    assert (z <= GSPLAT.near).sum() > 10 and ((z > GSPLAT.near) & (z < 0.2)).sum() > 5
    vis = ours.radii[:, 0] > 0
    np.testing.assert_array_equal(vis, ref["visible"])
    np.testing.assert_array_equal(vis, (z > GSPLAT.near) & (z < GSPLAT.far))


def _isotropic_3sigma(cov2d, floor):
    """ceil(3 sqrt(mid + sqrt(max(floor, mid^2 - det)))): INRIA's radius."""
    a, b, c = cov2d[:, 0], cov2d[:, 1], cov2d[:, 2]
    mid = 0.5 * (a + c)
    lam = mid + np.sqrt(np.maximum(floor, mid * mid - (a * c - b * b)))
    x = 3.0 * np.sqrt(lam)
    return np.ceil(x), x


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_radii(case):
    """Per-axis radii ceil(3.33 sqrt(cov2d_xx)), ceil(3.33 sqrt(cov2d_yy)), as gsplat's."""
    g, cam = _case(*case)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far)
    both = (ours.radii[:, 0] > 0) & ref["visible"]
    cov = ref["cov2d"][both]
    bad = (ours.radii[both].astype(np.int64) != ref["radii"][both]) & ~_ceil_ambiguous(3.33 * np.sqrt(cov[:, [0, 2]]))
    assert not bad.any(), f"radii differ from gsplat for Gaussians {np.flatnonzero(both)[bad.any(1)][:10]}"


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_culling_mask(case):
    g, cam = _case(*case)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far)
    assert (~ref["visible"]).sum() > 50 and ref["visible"].sum() > 50
    diff = (ours.radii[:, 0] > 0) != ref["visible"]
    # a radius exactly on a ceil boundary may round either way, and cull at the image edge
    cov = ref["cov2d"]
    ambiguous = _ceil_ambiguous(3.33 * np.sqrt(np.maximum(cov[:, [0, 2]], 0))).any(1)
    assert not (diff & ~ambiguous).any(), (
        f"culling differs from gsplat for Gaussians {np.flatnonzero(diff & ~ambiguous)[:10]}"
    )


def _alpha_support_tiles(proj_means2d, conics, opacities, W, H):
    """For each Gaussian, the tiles (16x16) holding a pixel centre where gsplat's compositing
    would use it: power <= 0 and min(0.999, o exp(power)) >= 1/255 (RasterizeToPixels3DGSFwd.cu)."""
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    px, py = jj.ravel(), ii.ravel()
    out = []
    for (u, v), (a, b, c), o in zip(proj_means2d, conics, opacities):
        dx, dy = u - px, v - py
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = np.minimum(0.999, o * np.exp(-sigma))
        hit = (sigma >= 0) & (alpha >= ALPHA_MIN)
        tx = (px[hit] // 16).astype(np.int64)
        ty = (py[hit] // 16).astype(np.int64)
        out.append((tx, ty))
    return out


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_tile_rects_cover_gsplat_alpha_support(case):
    """Every tile where gsplat composites a Gaussian must be in our tile rectangle
    (tile_rects = [tx0, tx1) x [ty0, ty1)), otherwise a GSPLAT render loses those pixels."""
    g, cam = _case(*case)
    ours = _project(g, cam, GSPLAT)
    ref = _gsplat(g, cam, GSPLAT.near, GSPLAT.far)
    W, H = cam.width, cam.height
    ids = np.flatnonzero((ours.radii[:, 0] > 0) & ref["visible"])
    support = _alpha_support_tiles(ref["means2d"][ids], ref["conics"][ids], g.opacities[ids], W, H)
    missing = []
    for k, (tx, ty) in zip(ids, support):
        x0, x1, y0, y1 = ours.tile_rects[k]
        out = (tx < x0) | (tx >= x1) | (ty < y0) | (ty >= y1)
        # gsplat's own rectangle covers its support (sanity check of the reference rule).
        u, v = ref["means2d"][k]
        rx, ry = ref["radii"][k]
        gx0, gx1 = max(0, math.floor((u - rx) / 16)), min(-(-W // 16), math.ceil((u + rx) / 16))
        gy0, gy1 = max(0, math.floor((v - ry) / 16)), min(-(-H // 16), math.ceil((v + ry) / 16))
        assert not ((tx < gx0) | (tx >= gx1) | (ty < gy0) | (ty >= gy1)).any()
        if out.any():
            missing.append(k)
    assert not missing, f"tile rectangles miss gsplat's alpha support for Gaussians {missing[:10]}"


# --------------------------------------------------------------------------------------------
# INRIA preset where its conventions coincide with gsplat's


def _inside_both_clamps(cam, means_c):
    """Gaussians whose x/z and y/z lie inside both INRIA's (+-1.3 tan_fov) and gsplat's
    (image edge + 0.3 tan_fov) Jacobian clamp windows: there the Jacobians are the same."""
    W, H, fx, fy, cx, cy = cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy
    tx, ty = 0.5 * W / fx, 0.5 * H / fy
    xz, yz = means_c[:, 0] / means_c[:, 2], means_c[:, 1] / means_c[:, 2]
    lx = min(1.3 * tx, (W - cx) / fx + 0.3 * tx, cx / fx + 0.3 * tx)
    ly = min(1.3 * ty, (H - cy) / fy + 0.3 * ty, cy / fy + 0.3 * ty)
    return (np.abs(xz) < lx) & (np.abs(yz) < ly)


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_inria_projection_matches_gsplat(case):
    """Same EWA maths: with a centred principal point the Jacobian clamps coincide (1.3 tan_fov);
    off-centre, they coincide inside both clamp windows."""
    g, cam = _case(*case)
    ours = _project(g, cam, INRIA)
    ref = _gsplat(g, cam, INRIA.near, 1e10)
    both = (ours.radii[:, 0] > 0) & ref["visible"]
    centred = case[3]
    if not centred:
        both &= _inside_both_clamps(cam, ref["means_c"])
    assert both.sum() > 30
    scale = np.abs(ref["means_c"]).max()
    np.testing.assert_allclose(ours.depths, ref["depths"], rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(ours.means2d[both], ref["means2d"][both], rtol=1e-6, atol=1e-3)
    assert _row_close(ours.cov2d[both], ref["cov2d"][both], 1e-5).all()
    assert _row_close(ours.conics[both], ref["conics"][both], 1e-5, ref["cov2d"][both], 2e-6).all()


@pytest.mark.parametrize("case", SCENES, ids=SCENE_IDS)
def test_inria_depth_culling_and_radius(case):
    """INRIA's near plane 0.2 (strict z > 0.2) and radius ceil(3 sqrt(lambda_max)) with the 0.1
    floor, evaluated on gsplat's 2D covariance."""
    g, cam = _case(*case, inner=True)
    ours = _project(g, cam, INRIA)
    ref = _gsplat(g, cam, INRIA.near, 1e10)
    z = ref["depths"]
    vis = ours.radii[:, 0] > 0
    np.testing.assert_array_equal(vis, z > 0.2)
    np.testing.assert_array_equal(vis, ref["visible"])
    iso, x = _isotropic_3sigma(ref["cov2d"], 0.1)
    r = ours.radii[:, 0]
    ok = (r == iso) | _ceil_ambiguous(x)
    assert ok[vis].all()
    np.testing.assert_array_equal(ours.radii[:, 0], ours.radii[:, 1])
