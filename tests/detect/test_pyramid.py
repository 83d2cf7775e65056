"""Multi-scale (image-pyramid) LunaNet inference: levels, exact coordinates, merging, options."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import bowl_heights, shade  # noqa: E402

from lunanet.camera import Ellipse, ellipse_to_conic  # noqa: E402
from lunanet.detect.lunanet import (  # noqa: E402
    PYRAMID_SCALES,
    SINGLE_SCALE,
    LunaNetDetector,
    parse_scales,
)
from lunanet.detect.postprocess import (  # noqa: E402
    merge_scales,
    probability_to_ellipses,
    rescale_ellipses,
)
from lunanet.errors import ConfigError  # noqa: E402

PYRAMID = PYRAMID_SCALES


@pytest.fixture(scope="module")
def pyr() -> LunaNetDetector:
    return LunaNetDetector(scales=PYRAMID)


def _soft_crater(r: float, *, blur_px: float = 4.0, seed: int = 0) -> np.ndarray:
    """A big bowl with a soft (blurred) rim: its walls are gentle slopes at full resolution."""
    z = bowl_heights((256, 256), [(128.0, 128.0, r)])
    img = cv2.GaussianBlur(shade(z, 0.4, 30.0), (0, 0), blur_px)
    img = img + np.random.default_rng(seed).normal(0.0, 0.01, img.shape)
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def _near(e: Ellipse | np.ndarray, x: float, y: float, r: float) -> bool:
    ex, ey, a, b = (e.x, e.y, e.a, e.b) if isinstance(e, Ellipse) else e[:4]
    return (np.hypot(ex - x, ey - y) <= max(2.0, 0.1 * r)
            and abs(np.sqrt(a * b) - r) <= 0.1 * r)


# --- the network on a big soft rim ------------------------------------------------------------


def test_a_big_soft_rim_missed_at_full_scale_is_found_by_the_pyramid(pyr: LunaNetDetector):
    img = _soft_crater(60.0)
    single = LunaNetDetector(scales=SINGLE_SCALE).detect(img)
    assert not any(_near(e, 128, 128, 60) for e in single)  # the case the pyramid is for
    levels = dict(pyr.detect_levels(img))
    assert set(levels) == set(PYRAMID)
    assert not any(_near(e, 128, 128, 60) for e in levels[1.0])
    assert any(_near(e, 128, 128, 60) for e in levels[0.25])  # seen whole when shrunk
    found = [e for e in pyr.detect(img) if _near(e, 128, 128, 60)]
    assert len(found) == 1  # found at two levels, kept once


def test_single_scale_is_the_plain_network_and_post_processing(pyr: LunaNetDetector) -> None:
    img = _soft_crater(20.0, blur_px=1.0, seed=2)
    one = LunaNetDetector(scales=(1.0,))
    assert one.detect(img) == probability_to_ellipses(one.probability(img), one.postprocess)
    # the full-scale level of the pyramid is exactly the single-scale result
    lv = dict(pyr.detect_levels(img))
    np.testing.assert_array_equal(lv[1.0], np.array([e.as_array() for e in one.detect(img)])
                                  .reshape(-1, 5))


# --- coordinates mapped back exactly ----------------------------------------------------------


@pytest.mark.parametrize("width", [240, 250])  # 250: 62 px at 1/4, so x and y scale differ
def test_levels_map_rims_back_to_full_resolution_pixels(width: int) -> None:
    # The "network" returns its input: a smooth ring band drawn at a known sub-pixel place, so
    # only the resampling and the mapping back are tested (a half-pixel convention error would
    # show as 0.5 px at 1/2 and 1.5 px at 1/4).
    det = LunaNetDetector(scales=PYRAMID)
    det._probability = lambda img: np.asarray(img, dtype=np.float32)
    yy, xx = np.mgrid[0:256, 0:width].astype(float)
    for cx, cy, r in [(120.3, 131.6, 40.0), (101.7, 90.2, 60.0)]:
        # (a floor of 0.02: no float32 subnormals in the tails)
        band = 0.02 + 0.96 * np.exp(-0.5 * ((np.hypot(xx - cx, yy - cy) - r) / 4.0) ** 2)
        levels = det.detect_levels(band.astype(np.float32))
        assert [s for s, _ in levels] == list(PYRAMID)
        for _s, e in levels:
            assert len(e) == 1
            np.testing.assert_allclose(e[0, :2], [cx, cy], atol=0.1)
            np.testing.assert_allclose(e[0, 2:4], [r, r], rtol=0.005)


def test_rescale_ellipses_is_the_exact_inverse_of_the_resampling() -> None:
    e = np.array([[30.2, 41.7, 12.0, 8.0, 0.6], [5.0, 6.0, 3.0, 3.0, 0.0]])
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    for sx, sy in [(0.5, 0.5), (0.248, 0.25), (2.0, 1.9)]:
        full = rescale_ellipses(e, sx, sy)
        for row, back in zip(e, full, strict=True):
            x, y, a, b, th = row
            u = x + a * np.cos(t) * np.cos(th) - b * np.sin(t) * np.sin(th)
            v = y + a * np.cos(t) * np.sin(th) + b * np.sin(t) * np.cos(th)
            pts = np.stack([(u + 0.5) / sx - 0.5, (v + 0.5) / sy - 0.5, np.ones_like(u)])
            q = np.einsum("in,ij,jn->n", pts, ellipse_to_conic(back), pts)
            np.testing.assert_allclose(q, 0.0, atol=1e-9)  # every point on the mapped rim
            assert back[2] >= back[3] > 0
    np.testing.assert_allclose(rescale_ellipses(e, 0.5, 0.5)[:, :4],
                               [[60.9, 83.9, 24.0, 16.0], [10.5, 12.5, 6.0, 6.0]])
    assert rescale_ellipses([], 0.5, 0.5).shape == (0, 5)
    with pytest.raises(ConfigError, match="scale factors"):
        rescale_ellipses(e, 0.0, 0.5)


# --- merging across levels --------------------------------------------------------------------


def test_merge_scales_keeps_one_per_crater_from_the_best_level() -> None:
    small_fine = [20.0, 30.0, 8.0, 8.0, 0.0]  # r 8: seen whole at full scale
    small_half = [20.6, 30.4, 8.6, 8.2, 0.0]
    big_fine = [120.0, 100.0, 41.0, 40.0, 0.0]  # r 40: 10 px at 1/4, 20 px at 1/2
    big_half = [121.0, 101.0, 40.0, 39.0, 0.0]
    big_quarter = [122.0, 99.0, 42.0, 40.0, 0.0]
    inner = [120.0, 100.0, 6.0, 6.0, 0.0]  # a small crater on the big one's floor
    out = merge_scales([(1.0, [small_fine, big_fine, inner]), (0.5, [small_half, big_half]),
                        (0.25, [big_quarter])])
    got = sorted((round(e.x, 1), round(e.y, 1)) for e in out)
    assert got == [(20.0, 30.0), (120.0, 100.0), (122.0, 99.0)]
    kept_big = [e for e in out if e.a > 30]
    assert kept_big == [Ellipse.from_array(np.array(big_quarter))]
    # nothing at a level that sees the rim whole: the level where it is smallest wins
    out = merge_scales([(1.0, [big_fine]), (0.5, [big_half])], max_radius_px=12.0)
    assert out == [Ellipse.from_array(np.array(big_half))]
    # duplicates inside one level are left to the post-processing's own merge: kept
    assert len(merge_scales([(1.0, [small_fine])])) == 1
    assert merge_scales([(1.0, []), (0.5, [])]) == []
    with pytest.raises(ConfigError, match="max_radius_px"):
        merge_scales([(1.0, [small_fine])], max_radius_px=0.0)
    with pytest.raises(ConfigError, match="scales"):
        merge_scales([(-1.0, [small_fine])])


# --- options, config and fingerprint ----------------------------------------------------------


def test_scales_option_validation_and_parsing() -> None:
    assert parse_scales("1, 0.25,0.5") == PYRAMID
    assert parse_scales("1") == SINGLE_SCALE
    assert LunaNetDetector(scales=[0.5, 1]).scales == (1.0, 0.5)
    assert PYRAMID_SCALES == (1.0, 0.5, 0.25)  # chosen on wac-val (model card)
    # the navigation loop's default stays what measured_noise.json was measured with
    assert LunaNetDetector().scales == SINGLE_SCALE
    for bad in ((), (0.0,), (1.0, 1.0), (5.0,), (float("nan"),), ("x",)):
        with pytest.raises(ConfigError, match="scales"):
            LunaNetDetector(scales=bad)
    with pytest.raises(ConfigError, match="comma-separated"):
        parse_scales("1,half")
    with pytest.raises(ConfigError, match="scale_max_radius_px"):
        LunaNetDetector(scale_max_radius_px=0)


def test_levels_too_small_for_the_network_are_skipped(pyr: LunaNetDetector) -> None:
    img = np.full((40, 40), 100, np.uint8)
    assert [s for s, _ in pyr.detect_levels(img)] == [1.0, 0.5]  # 10 px at 1/4: skipped
    assert pyr.detect(img) == []


def test_fingerprint_knows_the_pyramid_and_keeps_single_scale_unchanged() -> None:
    one = LunaNetDetector(scales=SINGLE_SCALE, flips=1)
    two = LunaNetDetector(scales=(1.0, 0.5), flips=1)
    assert one.fingerprint() != two.fingerprint() != LunaNetDetector(scales=PYRAMID).fingerprint()
    assert LunaNetDetector(scales=(0.5, 1.0), flips=1).fingerprint() == two.fingerprint()
    assert two.fingerprint() != LunaNetDetector(scales=(1.0, 0.5), flips=1,
                                                scale_max_radius_px=20).fingerprint()
    # single scale, one pass: the payload of before the pyramid and flip averaging, less the
    # arithmetic; the older fingerprint (which named it) is one of the accepted aliases, so
    # run folders of such runs still resume
    model = {"detector": "lunanet", "weights_sha256": one._weights_sha256,
             "postprocess": one.postprocess.to_dict(), "tile_px": one.tile_px,
             "overlap_px": one.overlap_px}
    text = json.dumps(model, sort_keys=True, default=str).encode()
    assert one.fingerprint() == hashlib.sha256(text).hexdigest()
    legacy = json.dumps({**model, "dtype": one.dtype}, sort_keys=True, default=str).encode()
    assert hashlib.sha256(legacy).hexdigest() in one.legacy_fingerprints()
    assert "scales=(1.0, 0.5)" in repr(two)


def test_build_detector_and_cli_take_scales(tmp_path: Path, capsys) -> None:
    from lunanet.cli import main
    from lunanet.detect.evaluate_real import build_detector

    assert build_detector("lunanet", scales=(1.0, 0.5)).scales == (1.0, 0.5)
    assert build_detector("lunanet").scales == PYRAMID_SCALES  # real images: the pyramid
    assert build_detector("lunanet", real_images=False).scales == SINGLE_SCALE
    with pytest.raises(ConfigError, match="lunanet detector only"):
        build_detector("trinary", scales=(1.0,))
    assert build_detector("lunanet", flips=2).flips == 2
    with pytest.raises(ConfigError, match="--flips applies to the lunanet detector only"):
        build_detector("trinary", flips=2)
    assert main(["evaluate-detector", "--detector", "lunanet", "--scales", "1,0",
                 "--frames", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scales" in err[0]
    img, js = tmp_path / "big.png", tmp_path / "d.json"
    cv2.imwrite(str(img), _soft_crater(60.0))
    assert main(["detect", str(img), "--scales", "1,0.5,0.25", "--json", str(js),
                 "--quiet"]) == 0
    assert any(_near(Ellipse(**d), 128, 128, 60) for d in json.loads(js.read_text())
               ["detections"])
    assert main(["detect", str(img), "--detector", "trinary", "--scales", "1", "--quiet"]) == 2
