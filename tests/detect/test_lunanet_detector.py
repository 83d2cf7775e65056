"""LunaNetDetector: shipped weights, checksum, bad input, any image size, CLI, regression."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import crater_image  # noqa: E402

from lunanet.camera import Ellipse  # noqa: E402
from lunanet.detect import (  # noqa: E402
    DETECTOR_NAMES,
    Detector,
    LunaNetDetector,
    detect_file,
    draw_overlay,
    get_detector,
    read_image,
)
from lunanet.detect.lunanet import DEFAULT_WEIGHTS, checksum_path, load_weights  # noqa: E402
from lunanet.errors import ConfigError, DataNotFoundError, ImageError, ModelError  # noqa: E402


@pytest.fixture(scope="module")
def det() -> LunaNetDetector:
    return LunaNetDetector()


@pytest.fixture(scope="module")
def bowls() -> np.ndarray:
    return crater_image([(70, 80, 20), (170, 150, 30), (60, 200, 12)], 0.4, seed=3)


def test_default_detector_loads_the_shipped_weights(det: LunaNetDetector) -> None:
    assert det.name == "lunanet"
    assert isinstance(det, Detector)
    assert Path(det.info["path"]) == DEFAULT_WEIGHTS
    assert checksum_path(DEFAULT_WEIGHTS).is_file()
    assert checksum_path(DEFAULT_WEIGHTS).name == "lunanet_unet.sha256.json"  # shipped: *.json
    assert 0 < det.threshold < 1
    # the trained network's count (the inference copy has its batch norms folded away)
    assert det.info["n_parameters"] == det.info["meta"]["n_parameters"]
    assert DEFAULT_WEIGHTS.stat().st_size < 10_000_000  # "a few MB"


def test_registry(det: LunaNetDetector, bowls: np.ndarray) -> None:
    assert DETECTOR_NAMES == ("lunanet", "trinary", "truth")
    assert isinstance(get_detector("lunanet"), LunaNetDetector)
    assert get_detector("LunaNet", threshold=0.5).threshold == 0.5
    # The protocol's sun keyword is accepted and ignored.
    assert det.uses_sun is False
    assert det.detect(bowls, sun_azimuth_image_rad=1.0) == det.detect(bowls)
    with pytest.raises(ConfigError, match="lunanet, trinary, truth"):
        get_detector("hough")


def test_trinary_from_the_registry() -> None:
    pytest.importorskip("lunanet.detect.trinary")
    d = get_detector("trinary")
    assert d.name == "trinary" and isinstance(d, Detector)


@pytest.mark.parametrize("shape", [(256, 256), (100, 300), (37, 61)])
def test_any_size_gives_ellipses_in_the_image(det: LunaNetDetector, bowls: np.ndarray,
                                              shape: tuple[int, int]) -> None:
    img = cv2.resize(bowls, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    assert det.probability(img).shape == shape
    out = det.detect(img)
    assert isinstance(out, list) and all(isinstance(e, Ellipse) for e in out)
    for e in out:
        assert -shape[1] <= e.x <= 2 * shape[1] and -shape[0] <= e.y <= 2 * shape[0]


def test_uint16_and_float_inputs_agree_with_uint8(bowls: np.ndarray) -> None:
    det = LunaNetDetector(dtype="float32")  # input handling, not arithmetic, is tested here
    p8 = det.probability(bowls)
    p16 = det.probability(bowls.astype(np.uint16) * 257)
    pf = det.probability(bowls.astype(np.float32) / 255.0)
    np.testing.assert_allclose(p16, p8, atol=1e-4)
    np.testing.assert_allclose(pf, p8, atol=1e-4)
    # 12-bit data in a 16-bit container: the network standardises, so the map hardly changes
    p12 = det.probability(bowls.astype(np.uint16) * 16)
    np.testing.assert_allclose(p12, p8, atol=1e-3)


def test_large_images_are_tiled_and_agree_with_whole(det: LunaNetDetector) -> None:
    rng = np.random.default_rng(0)
    craters = [(rng.uniform(30, 370), rng.uniform(30, 370), rng.uniform(8, 25))
               for _ in range(12)]
    img = crater_image(craters, 1.0, shape=(400, 400), seed=1)
    tiled = LunaNetDetector(tile_px=256, overlap_px=64)
    whole = LunaNetDetector(tile_px=512)
    pt, pw = tiled.probability(img), whole.probability(img)
    assert pt.shape == pw.shape == (400, 400)
    # Tiles see their own statistics and a truncated context, so the maps differ a little,
    # but they are the same map away from the seams.
    assert np.median(np.abs(pt - pw)) < 0.02


def test_threads_are_restored(det: LunaNetDetector, bowls: np.ndarray) -> None:
    before = torch.get_num_threads()
    det.detect(bowls)
    assert torch.get_num_threads() == before


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((64, 64, 3), np.uint8), "colour"),
        (np.zeros((0, 0), np.uint8), "at least 16x16"),
        (np.zeros((8, 8), np.uint8), "at least 16x16"),
        (np.full((32, 32), np.nan, np.float32), "NaN"),
        (np.zeros((32, 32), np.int32), "dtype"),
        (np.full((32, 32), 2.0, np.float32), r"\[0, 1\]"),
        ([[0, 1], [2, 3]], "numpy array"),
    ],
)
def test_bad_images_are_clear_errors(det: LunaNetDetector, bad, match: str) -> None:
    with pytest.raises(ImageError, match=match):
        det.detect(bad)


# --- weights files --------------------------------------------------------------------------


def _copy_weights(tmp_path: Path) -> Path:
    dst = tmp_path / "w.pt"
    shutil.copy(DEFAULT_WEIGHTS, dst)
    shutil.copy(checksum_path(DEFAULT_WEIGHTS), checksum_path(dst))
    return dst


def test_a_corrupt_weights_file_fails_its_checksum(tmp_path: Path) -> None:
    w = _copy_weights(tmp_path)
    LunaNetDetector(w)  # the intact copy loads
    data = bytearray(w.read_bytes())
    data[len(data) // 2] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(ModelError, match="checksum mismatch"):
        LunaNetDetector(w)


def test_a_wrong_expected_digest_is_refused(tmp_path: Path) -> None:
    w = _copy_weights(tmp_path)
    with pytest.raises(ModelError, match="checksum mismatch"):
        LunaNetDetector(w, expected_sha256="0" * 64)


def test_files_that_are_not_weights_are_model_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file at all")
    with pytest.raises(ModelError, match="not a readable"):
        load_weights(junk)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(ModelError, match="not a LunaNet weights file"):
        load_weights(other)
    wrong = tmp_path / "wrong.pt"
    blob = torch.load(DEFAULT_WEIGHTS, weights_only=True)
    blob["unet_config"] = {**blob["unet_config"], "width": blob["unet_config"]["width"] * 2}
    torch.save(blob, wrong)
    # A lunanet-unet/2 file carries the digest of its own content, so the edited network is
    # caught by that check before the shapes are tried; a format-1 file fails on the shapes.
    with pytest.raises(ModelError, match="do not fit|digest stored in the file"):
        load_weights(wrong)
    bad_sidecar = tmp_path / "x.pt"
    shutil.copy(DEFAULT_WEIGHTS, bad_sidecar)
    checksum_path(bad_sidecar).write_text('{"sha256": "oops"}\n')
    with pytest.raises(ModelError, match="SHA-256"):
        load_weights(bad_sidecar)
    checksum_path(bad_sidecar).write_text("not json\n")
    with pytest.raises(ModelError, match="not valid"):
        load_weights(bad_sidecar)
    with pytest.raises(DataNotFoundError, match="no LunaNet weights"):
        load_weights(tmp_path / "missing.pt")


def test_bad_detector_options() -> None:
    with pytest.raises(ConfigError):
        LunaNetDetector(threshold=1.5)
    with pytest.raises(ConfigError):
        LunaNetDetector(tile_px=100)
    with pytest.raises(ConfigError):
        LunaNetDetector(threads=0)
    for bad in (3, 0, True, 2.5):
        with pytest.raises(ConfigError, match="flips must be one of 1, 2, 4, 8"):
            LunaNetDetector(flips=bad)


@pytest.mark.parametrize("shape", [(64, 64), (40, 72)])
def test_flip_averaging_is_the_mean_of_the_flipped_images_maps(shape) -> None:
    img = np.random.default_rng(3).integers(0, 256, shape, dtype=np.uint8)
    one = LunaNetDetector(dtype="float32", flips=1)
    flips = [lambda a: a, lambda a: a[:, ::-1], lambda a: a[::-1], lambda a: a[::-1, ::-1]]
    flips += [lambda a, f=f: f(a).T for f in flips]  # each flip undone by itself (then .T)
    undo = flips[:4] + [lambda a, f=f: f(a.T) for f in flips[:4]]
    maps = [u(one.probability(np.ascontiguousarray(f(img))))
            for f, u in zip(flips, undo, strict=True)]
    for n in (1, 2, 4, 8):
        avg = LunaNetDetector(dtype="float32", flips=n).probability(img)
        np.testing.assert_allclose(avg, np.mean(maps[:n], axis=0), atol=1e-5)
    assert LunaNetDetector(dtype="float32", flips=1).fingerprint() == one.fingerprint()
    assert LunaNetDetector(dtype="float32", flips=2).fingerprint() != one.fingerprint()


# --- files and the command line --------------------------------------------------------------


def test_read_image_accepts_8_and_16_bit_and_refuses_the_rest(tmp_path: Path,
                                                              bowls: np.ndarray) -> None:
    p8, p16 = tmp_path / "a.png", tmp_path / "b.tif"
    cv2.imwrite(str(p8), bowls)
    cv2.imwrite(str(p16), bowls.astype(np.uint16) * 257)
    assert read_image(p8).dtype == np.uint8 and read_image(p16).dtype == np.uint16
    colour = tmp_path / "c.png"
    cv2.imwrite(str(colour), np.dstack([bowls] * 3))
    with pytest.raises(ImageError, match="colour"):
        read_image(colour)
    trunc = tmp_path / "t.png"
    trunc.write_bytes(p8.read_bytes()[:200])
    with pytest.raises(ImageError, match="truncated"):
        read_image(trunc)
    with pytest.raises(ImageError, match="no image file"):
        read_image(tmp_path / "nope.png")


def test_cli_detect_writes_json_and_overlay(tmp_path: Path, bowls: np.ndarray) -> None:
    from lunanet.cli import main

    img, js, ov = tmp_path / "f.png", tmp_path / "out.json", tmp_path / "ov.png"
    cv2.imwrite(str(img), bowls)
    rc = main(["detect", str(img), "--detector", "lunanet", "--json", str(js),
               "--overlay", str(ov), "--quiet"])
    assert rc == 0
    payload = json.loads(js.read_text())
    assert payload["detector"] == "lunanet" and payload["width"] == 256
    assert isinstance(payload["detections"], list)
    for d in payload["detections"]:
        assert set(d) == {"x", "y", "a", "b", "theta"}
    overlay = cv2.imread(str(ov), cv2.IMREAD_UNCHANGED)
    assert overlay.shape == (256, 256, 3)


def test_cli_detect_bad_image_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    from lunanet.cli import main

    colour = tmp_path / "c.png"
    cv2.imwrite(str(colour), np.zeros((32, 32, 3), np.uint8))
    assert main(["detect", str(colour), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "colour" in err[0]
    assert main(["detect", str(colour), "--detector", "nope", "--quiet"]) == 2


def test_overlay_draws_the_ellipses(bowls: np.ndarray, tmp_path: Path) -> None:
    e = Ellipse(100.0, 120.0, 30.0, 28.0, 0.2)
    pic = draw_overlay(bowls, [e], tmp_path / "o.png")
    green = (pic[:, :, 1] == 255) & (pic[:, :, 0] == 0)
    ys, xs = np.nonzero(green)
    assert abs(xs.mean() - 100) < 3 and abs(ys.mean() - 120) < 3
    with pytest.raises(ConfigError, match=".png"):
        draw_overlay(bowls, [e], tmp_path / "o.unknownext")


def test_detect_file_roundtrip(tmp_path: Path, bowls: np.ndarray) -> None:
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), bowls)
    out = detect_file(img, "lunanet")
    assert out["n_detections"] == len(out["detections"]) and out["detect_ms"] > 0


# --- regression on a fixed rendered frame ------------------------------------------------------

# Measured with the shipped weights (training run .train/real7: real6 fine-tuned on 192 px crops,
# best step 3,000, threshold 0.7) and the default flip averaging (2 passes): 35 detections, 24 of
# the 27 recall-eligible catalog craters found (recall 0.889), precision 0.943. (real6, one pass:
# 25/27, 0.926, precision 0.925; real3: 23/27, 0.852, precision 0.935; run4, trained on
# synthetic frames only: 26/27, 0.963, precision 1.0.)
# The floors sit below those figures; when new weights are shipped, re-measure with
#   .venv/bin/pytest tests/detect/test_lunanet_detector.py -k regression -s
# and set them to just below the new figures.
REGRESSION_MIN_RECALL = 0.88
REGRESSION_MIN_PRECISION = 0.90


def test_regression_shipped_model_on_a_fixed_rendered_frame(det: LunaNetDetector) -> None:
    render = pytest.importorskip("lunanet.render")
    from lunanet.camera import Camera
    from lunanet.detect.metrics import match_detections
    from lunanet.protocol import FrameSpec

    # A held-out place (east longitude 160 deg), 120 km altitude (656 m/px), sun 30 deg.
    spec = FrameSpec.at(5.0, 160.0, 120e3, 0.3)
    frame = render.render_frame(spec.pose, Camera(), render.Sun(30.0, 120.0), 1.0, 1)
    found = det.detect(frame.image)
    m = match_detections(found, frame.truth.ellipses, frame.truth.catalog_id, (256, 256))
    print(f"regression frame: {len(found)} detections, {m.eligible_found}/{m.n_eligible} "
          f"eligible found, recall {m.recall:.3f}, precision {m.precision:.3f}")
    assert m.n_eligible >= 20  # the frame is a meaningful test
    assert m.recall >= REGRESSION_MIN_RECALL
    assert m.precision >= REGRESSION_MIN_PRECISION


def test_inference_model_is_fused_and_equals_the_trained_network(bowls: np.ndarray) -> None:
    det32 = LunaNetDetector(dtype="float32", flips=1)  # one pass: the trained network's map
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in det32.model.modules())
    trained, _ = load_weights()
    np.testing.assert_allclose(det32.probability(bowls), trained.predict_proba(bowls / 255.0),
                               atol=1e-4)


def test_bfloat16_inference_finds_the_same_craters(bowls: np.ndarray) -> None:
    from lunanet.detect.lunanet import cpu_has_bf16

    det32, det16 = LunaNetDetector(dtype="float32"), LunaNetDetector(dtype="bfloat16")
    assert det16.dtype == "bfloat16" and det32.dtype == "float32"
    assert LunaNetDetector().dtype == ("bfloat16" if cpu_has_bf16() else "float32")
    p32, p16 = det32.probability(bowls), det16.probability(bowls)
    assert p16.dtype == np.float32 and np.abs(p16 - p32).max() < 0.25
    a, b = det32.detect(bowls), det16.detect(bowls)
    assert len(a) == len(b) >= 3
    for e in a:  # every float32 rim has a bfloat16 twin within half a pixel
        assert min(np.hypot(e.x - f.x, e.y - f.y) + abs(e.radius - f.radius) for f in b) < 0.5
    with pytest.raises(ConfigError, match="dtype"):
        LunaNetDetector(dtype="float16")


# --- regression on real LROC WAC tiles (validation region) -------------------------------------

# Three orthographic 256x256 tiles of the WAC validation region at 1,895 m/px with the catalog
# rims inside them (tests/data/make_wac_fixtures.py; public-domain imagery). The floors sit just
# below what the shipped weights measure.
# real7 weights with the default flip averaging (2): precision 0.967, recall 0.588 (F1 0.731);
# real6 single pass: 0.875 / 0.529 (0.660); real3: 0.883 / 0.471 (0.614); run4: 1.000 / 0.196.
WAC_REGRESSION_MIN_RECALL = 0.55
WAC_REGRESSION_MIN_PRECISION = 0.92
WAC_TILES = Path(__file__).resolve().parents[1] / "data" / "wac_val_tiles.npz"


def test_regression_shipped_model_on_real_wac_tiles(det: LunaNetDetector) -> None:
    from lunanet.detect.metrics import aggregate_matches, match_detections

    with np.load(WAC_TILES) as z:
        images, truth, cid, off = z["images"], z["truth"], z["catalog_id"], z["offsets"]
    matches = []
    for i, img in enumerate(images):
        t, c = truth[off[i]:off[i + 1]], cid[off[i]:off[i + 1]]
        matches.append(match_detections(det.detect(img), t, c, img.shape))
    s = aggregate_matches(matches)
    print(f"WAC tiles: precision {s.precision:.3f}, recall {s.recall:.3f}, F1 {s.f1:.3f}")
    assert sum(m.n_eligible for m in matches) >= 40  # a meaningful test
    assert s.recall >= WAC_REGRESSION_MIN_RECALL
    assert s.precision >= WAC_REGRESSION_MIN_PRECISION


def test_cli_flips_option(tmp_path: Path, bowls: np.ndarray, capsys) -> None:
    from lunanet.cli import main

    img = tmp_path / "bowls.png"
    cv2.imwrite(str(img), bowls)
    out = tmp_path / "d.json"
    assert main(["detect", str(img), "--flips", "2", "--json", str(out), "--quiet"]) == 0
    want = LunaNetDetector(flips=2).detect(bowls)
    assert json.loads(out.read_text())["n_detections"] == len(want)
    assert main(["detect", str(img), "--flips", "3", "--quiet"]) == 2
    assert "flips must be one of 1, 2, 4, 8" in capsys.readouterr().err
    assert main(["detect", str(img), "--detector", "trinary", "--flips", "2", "--quiet"]) == 2
    assert "--flips applies to the lunanet detector only" in capsys.readouterr().err
