"""Real-image detector evaluation (detect.evaluate_real) and the trinary parameter sets.

Fixtures are generated in ``tmp_path`` (a NAC-style image folder with labels, a GeoTIFF with
craters and a tiny catalog); nothing reads /work/shared.
"""

import csv
import json

import cv2
import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.crs import CRS

from lunanet import moon
from lunanet.camera import Ellipse
from lunanet.catalog import CraterCatalog
from lunanet.cli import main
from lunanet.detect import get_detector
from lunanet.detect.evaluate_real import (
    IMAGE_SETS,
    TRINARY_REAL_PARAMS,
    apply_brightness,
    build_detector,
    evaluate_frames,
    evaluate_on_images,
    load_image_set,
)
from lunanet.detect.trinary import PARAM_SETS, TrinaryEdgeDetector, TrinaryParams, named_params
from lunanet.errors import ConfigError, ImageError
from lunanet.render.imagery import ImageFrame

MOON_LONLAT = CRS.from_proj4("+proj=longlat +R=1737400 +no_defs")


class Oracle:
    """Returns preset ellipses per image (looked up by content); records what it was given."""

    name = "oracle"

    def __init__(self, answers):
        self.answers = answers  # bytes of the image at brightness 1 -> list of (x, y, a, b, t)
        self.seen = []

    def detect(self, image):
        self.seen.append(image.copy())
        key = image.tobytes()
        for k, v in self.answers.items():
            if k == key:
                return [Ellipse(*row) for row in v]
        return []


def _nac_fixture(root):
    d = root / "nac_craters"
    (d / "images").mkdir(parents=True)
    rows = []
    for i, name in enumerate(("A.png", "B.png", "C.png")):
        img = np.full((96, 96), 100 + 10 * i, np.uint8)
        cv2.circle(img, (40, 40), 10, 30, -1)
        cv2.imwrite(str(d / "images" / name), img)
        rows += [(name, "test", 1, 40.0, 40.0, 20.0, 1),   # r 10, eligible
                 (name, "test", 2, 70.0, 20.0, 12.0, 1),   # r 6, eligible
                 (name, "test", 3, 90.0, 90.0, 16.0, 1),   # cut by the edge: not eligible
                 (name, "test", 4, 10.0, 80.0, 6.0, 1)]    # r 3: too small for recall
    with open(d / "nac_craters.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "split", "crater_id", "x_px", "y_px", "diameter_px", "box_w_px",
                    "box_h_px", "centre_in_image"])
        for r in rows:
            w.writerow([*r[:6], r[5], r[5], r[6]])
    return root


def _frame(image, truth, name="t"):
    truth = np.asarray(truth, float).reshape(-1, 5)
    return ImageFrame(name, image, truth, np.arange(len(truth)))


# -- brightness -------------------------------------------------------------------------------


def test_apply_brightness_scales_rounds_and_clips():
    img = np.array([[0, 10, 100, 200, 255]] * 16, np.uint8)
    np.testing.assert_array_equal(apply_brightness(img, 1.3)[0], [0, 13, 130, 255, 255])
    np.testing.assert_array_equal(apply_brightness(img, 0.7)[0], [0, 7, 70, 140, 178])
    assert apply_brightness(img, 1.0) is img
    assert apply_brightness(img, 0.7).dtype == np.uint8
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError):
            apply_brightness(img, bad)
    with pytest.raises(ImageError):
        apply_brightness(img.astype(np.uint16), 1.3)


# -- scoring ----------------------------------------------------------------------------------


def test_evaluate_frames_scores_against_truth():
    img = np.full((64, 64), 90, np.uint8)
    truth = [[20, 20, 6, 6, 0], [45, 40, 8, 8, 0], [60, 60, 10, 10, 0]]  # last: cut by edge
    oracle = Oracle({img.tobytes(): [(20.5, 20, 6.2, 6, 0),   # match
                                      (10, 50, 5, 5, 0)]})    # false
    ev = evaluate_frames(oracle, [_frame(img, truth)])
    s = ev.score
    assert (s.n_detections, s.n_true_positives, s.n_eligible, s.n_eligible_found) == (2, 1, 2, 1)
    assert s.precision == pytest.approx(0.5) and s.recall == pytest.approx(0.5)
    d = ev.to_dict()
    for key in ("detector", "precision", "recall", "f1", "center_error_px", "radius_error_frac",
                "ms_per_frame", "recall_by_radius", "recall_by_radius_px", "n_tiles", "n_true",
                "brightness", "sun_given", "tiles"):
        assert key in d, key
    assert d["n_tiles"] == 1 and d["n_true"] == 2 and d["brightness"] == 1.0
    assert d["tiles"][0]["n_detections"] == 2 and d["tiles"][0]["f1"] == pytest.approx(0.5)
    bins = {b["r_min_px"]: b for b in d["recall_by_radius"]}
    assert bins[6.0]["n_eligible"] == 2 and bins[6.0]["n_found"] == 1
    assert bins[6.0]["recall"] == 0.5 and bins[4.0]["n_eligible"] == 0
    assert d["recall_by_radius"] == d["recall_by_radius_px"]
    json.dumps(d, allow_nan=False)
    with pytest.raises(ConfigError):
        evaluate_frames(oracle, [])


def test_brightness_reaches_the_detector():
    img = np.full((32, 32), 100, np.uint8)
    oracle = Oracle({})
    evaluate_frames(oracle, [_frame(img, [])], brightness=1.3)
    assert oracle.seen[0].dtype == np.uint8 and (oracle.seen[0] == 130).all()


# -- image sets -------------------------------------------------------------------------------


def test_nac_set_end_to_end_with_overlay(tmp_path):
    root = _nac_fixture(tmp_path)
    frames, info = load_image_set("nac-test", real_dir=root)
    assert len(frames) == 3 and info["tile_px"] is None
    assert len(info["data_files"]) == 4  # labels + 3 images, with checksums
    assert all(len(f["sha256"]) == 64 for f in info["data_files"])
    answers = {f.image.tobytes(): [(40, 40, 10, 10, 0)] for f in frames}
    answers[frames[2].image.tobytes()] = [(40, 40, 10, 10, 0), (70, 20, 6, 6, 0)]
    sheet_path = tmp_path / "sheet.png"
    ev = evaluate_on_images(Oracle(answers), "nac-test", real_dir=root, overlay=sheet_path)
    d = ev.to_dict()
    assert d["images"] == "nac-test" and d["n_tiles"] == 3 and d["n_true"] == 6
    assert d["recall"] == pytest.approx(4 / 6) and d["precision"] == 1.0
    assert d["overlay"] == str(sheet_path)
    sheet = cv2.imread(str(sheet_path))
    assert sheet is not None and sheet.shape[1] == 2 * 384  # 3 tiles: 2 best, 1 worst
    # The best tile (all found) sits top-left, its matched detections drawn cyan and no
    # missed crater red; the worst tiles (bottom row) show the missed r = 6 px crater in red.
    assert ev.per_tile()[2]["f1"] == 1.0
    cell = sheet[24:24 + 384, :384].reshape(-1, 3).astype(int)
    red = (cell[:, 2] > 200) & (cell[:, 1] < 60) & (cell[:, 0] < 60)
    cyan = (cell[:, 0] > 200) & (cell[:, 1] > 200) & (cell[:, 2] < 60)
    assert cyan.sum() > 50 and red.sum() == 0
    low = sheet[24 + 384 + 34:, :].reshape(-1, 3).astype(int)
    assert ((low[:, 2] > 200) & (low[:, 1] < 60) & (low[:, 0] < 60)).sum() > 20


def test_geotiff_folder_set(tmp_path):
    res = 0.02
    h, w = 160, 160
    west, north = 20.0, 1.6
    lat = north - (np.arange(h) + 0.5) * res
    lon = west + (np.arange(w) + 0.5) * res
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    img = np.full((h, w), 120.0)
    craters = [(0.0, 21.6, 8000.0), (0.8, 20.8, 6000.0)]
    for lat_c, lon_c, r in craters:
        dx = np.radians(lo - lon_c) * moon.RADIUS_M * np.cos(np.radians(lat_c))
        dy = np.radians(la - lat_c) * moon.RADIUS_M
        img[np.hypot(dx, dy) < r] = 40.0
    folder = tmp_path / "geo"
    folder.mkdir()
    with rasterio.open(folder / "scene.tif", "w", driver="GTiff", height=h, width=w, count=1,
                       dtype="uint8", crs=MOON_LONLAT,
                       transform=Affine(res, 0.0, west, 0.0, -res, north)) as ds:
        ds.write(img.astype(np.uint8), 1)
    cat = CraterCatalog(np.array([c[0] for c in craters]), np.array([c[1] for c in craters]),
                        np.array([2 * c[2] / 1e3 for c in craters]), np.zeros(2, np.int8),
                        np.array(["", ""]))
    frames, info = load_image_set(folder, catalog=cat, stride_px=32)
    assert frames and info["truth"].startswith("catalog")
    answers = {f.image.tobytes(): [tuple(t) for t in f.truth] for f in frames}
    ev = evaluate_on_images(Oracle(answers), str(folder), catalog=cat, stride_px=32)
    assert ev.score.precision == 1.0 and ev.score.recall == 1.0
    assert ev.score.n_eligible >= 1


def test_unknown_image_set_and_bad_options(tmp_path):
    with pytest.raises(ConfigError, match="wac-test"):
        load_image_set("wac-nowhere")
    with pytest.raises(ConfigError, match="neither"):
        load_image_set(str(tmp_path / "missing"))
    with pytest.raises(ConfigError):
        evaluate_on_images(Oracle({}), "nac-test", brightness=0.0)
    with pytest.raises(ConfigError):
        evaluate_on_images(Oracle({}), "nac-test", stride_px=0)
    assert "wac-test" in IMAGE_SETS and "nac-test" in IMAGE_SETS


def test_cli_images_nac(tmp_path, capsys):
    root = _nac_fixture(tmp_path)
    out = tmp_path / "r.json"
    code = main(["evaluate-detector", "--detector", "trinary", "--images", "nac-test",
                 "--real-dir", str(root), "--brightness", "0.7", "--json", str(out),
                 "--overlay", str(tmp_path / "o.png")])
    assert code == 0
    d = json.loads(out.read_text())
    assert d["images"] == "nac-test" and d["brightness"] == 0.7 and d["n_tiles"] == 3
    assert d["detector_params"] == TRINARY_REAL_PARAMS and d["n_true"] == 6
    assert (tmp_path / "o.png").is_file()
    assert "recall r 6-9 px" in capsys.readouterr().out
    assert main(["evaluate-detector", "--detector", "trinary", "--images", "nac-test",
                 "--real-dir", str(tmp_path / "nope"), "--quiet"]) == 2


# -- trinary parameter sets -------------------------------------------------------------------


def test_trinary_parameter_sets():
    assert get_detector("trinary").params == TrinaryParams()
    assert get_detector("trinary").params_name == "synthetic"
    wac = get_detector("trinary", params="wac")
    assert wac.params_name == "wac" and wac.params == named_params("wac")
    assert set(PARAM_SETS) == {"synthetic", "wac"}
    assert named_params("wac") != TrinaryParams()  # the re-tune changed something
    assert TrinaryEdgeDetector("wac", k_lit=2.0).params_name == "wac+overrides"
    with pytest.raises(ConfigError, match="synthetic"):
        get_detector("trinary", params="nope")
    assert build_detector("trinary").params_name == TRINARY_REAL_PARAMS
    assert build_detector("trinary", real_images=False).params_name == "synthetic"
    with pytest.raises(ConfigError):
        build_detector("trinary", weights="x.pt")
