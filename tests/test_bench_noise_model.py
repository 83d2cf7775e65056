"""Helpers of benchmarks/bench_noise_model.py that need no data: fit, association, geometry."""

from __future__ import annotations

import json

import numpy as np
import pytest
from benchmarks import bench_noise_model as bn  # noqa: E402

from lunanet.camera import Camera, project_points  # noqa: E402
from lunanet.render import pose_over  # noqa: E402


def test_fit_recovers_a_known_radius_model():
    rng = np.random.default_rng(0)
    r = rng.uniform(2.5e3, 10e3, 1500)
    noise = np.full(len(r), 60.0**2)
    sig = np.sqrt(150.0**2 + (0.07 * r) ** 2 + noise)
    e = rng.normal(0.0, 1.0, (len(r), 2)) * sig[:, None]
    fit = bn._fit_static(e, r, noise)
    assert fit["s0_m"] == pytest.approx(150.0, rel=0.25)
    assert fit["k_radius"] == pytest.approx(0.07, rel=0.06)
    assert fit["clipped_fraction"] < 0.01
    # Gross outliers are clipped, not absorbed into the sigma.
    e[:30] *= 30.0
    fit2 = bn._fit_static(e, r, noise)
    assert fit2["clipped"] >= 30
    assert fit2["k_radius"] == pytest.approx(0.07, rel=0.1)


def test_association_is_one_to_one_and_loose():
    truth = np.array([[100.0, 100.0, 20.0, 20.0, 0.0], [103.0, 100.0, 5.0, 5.0, 0.0],
                      [200.0, 50.0, 8.0, 8.0, 0.0]])
    det = np.array([[106.0, 101.0, 21.0, 19.0, 0.0],  # 6 px off a 20 px rim: kept (< 0.5 r)
                    [104.0, 100.0, 5.2, 5.0, 0.0],  # the small one
                    [200.0, 62.0, 8.0, 8.0, 0.0]])  # 12 px off an 8 px rim: not kept
    di, ti = bn._associate(det, truth)
    assert dict(zip(di.tolist(), ti.tolist(), strict=True)) == {0: 0, 1: 1}
    assert bn._associate(det[:0], truth)[0].size == 0


def test_ground_points_invert_the_projection():
    cam = Camera()
    pose = pose_over(5.0, -20.0, 100.0, heading_deg=30.0)
    from lunanet import moon

    c = moon.unit_vector_from_latlon(np.radians(5.3), np.radians(-19.8)) * (moon.RADIUS_M - 2e3)
    east, north, up = moon.enu_frame(np.radians(5.3), np.radians(-19.8))
    p = c + 700.0 * east - 300.0 * north  # on the tangent plane at c
    xy, _ = project_points(cam, pose, np.stack([c, p]))
    g = bn._ground_points(cam, pose, xy, np.stack([c, c]))
    np.testing.assert_allclose(g[0], c, atol=1e-3)
    d = g[1] - g[0]
    assert d @ east == pytest.approx(700.0, abs=1e-3)
    assert d @ north == pytest.approx(-300.0, abs=1e-3)


def test_analysis_splits_static_offsets_from_per_frame_noise():
    rng = np.random.default_rng(1)
    obs = []
    for c in range(300):
        r = float(rng.uniform(2.5e3, 10e3))
        static = rng.normal(0, 0.07 * r, 2)
        for j in range(3):
            gsd = 550.0
            off = static + rng.normal(0, 1.0 * gsd, 2)  # 1 px per frame
            obs.append({"track": c, "frame": j, "catalog_id": c, "source": 1, "radius_m": r,
                        "gsd_m": gsd, "offset_px": list(off / gsd), "offset_en_m": list(off),
                        "sun_en": [1.0, 0.0], "radius_px": r / gsd, "radius_ratio": 0.0})
    a = bn._analyse(obs)
    assert a["pixel_noise"]["sigma_px_per_axis_rms"] == pytest.approx(1.0, rel=0.1)
    assert a["pixel_noise"]["sigma_px_robust"] == pytest.approx(1.0, rel=0.15)
    fit = a["povilaitis2018"]["fit"]
    assert fit["k_radius"] == pytest.approx(0.07, rel=0.15)
    # The 1 px left in a 3-frame mean is 318 m; the fit takes it out instead of calling it s0.
    assert fit["s0_m"] < 150.0
    assert "head2010" not in a


def _result(map_name: str, sources: dict[str, float]) -> dict:
    """A minimal analysed result: one detector, landmark fits ``{source: k_radius}``."""
    a = {src: {"fit": {"s0_m": 50.0, "k_radius": k, "clipped_fraction": 0.01},
               "calibration": {"mean_nis_over_2": 1.0}} for src, k in sources.items()}
    a["measurement"] = {
        "pixel_sigma_px": 0.2, "pixel_sigma_px_rms": 0.25, "observations": 10,
        "radius_vs_catalog": {"sigma_frac": 0.1}, "radius": {"bias_frac": 0.0, "sigma_frac": 0.05},
        "static_px": {"sigma_px_robust": 0.3}, "tails": {"beyond_3_sigma": 0.01},
    }
    return {"command": f"python -m benchmarks.bench_noise_model --map {map_name}", "frames": 10,
            "tracks": 2, "per_track": 5, "spacing_frames": 10, "seed": 0, "world_seed": 0,
            "region": "train", "brightness": 1.0, "world": "real",
            "map": {"source": map_name}, "detectors": {"trinary": a}}


def test_a_run_on_the_dense_map_adds_its_landmark_figures(tmp_path):
    path = tmp_path / "measured_noise.json"
    bn.write_package_data(path, _result("head-povilaitis",
                                        {"head2010": 0.1, "povilaitis2018": 0.08}), None)
    before = json.loads(path.read_text())["detectors"]["trinary"]["real"]
    assert set(before["landmark"]) == {"head2010", "povilaitis2018"}
    bn.write_package_data(path, _result("lu1319381", {"lu1319381": 0.07}), None)
    after = json.loads(path.read_text())["detectors"]["trinary"]["real"]
    # LU's figure joins; everything measured on the default map stays as it was.
    assert after["landmark"]["lu1319381"] == {"s0_m": 50.0, "k_radius": 0.07}
    assert after["landmark"]["head2010"] == before["landmark"]["head2010"]
    assert after["pixel_sigma_px"] == before["pixel_sigma_px"]
    assert after["provenance"] == before["provenance"]
    assert after["landmark_provenance"]["lu1319381"]["map"] == "lu1319381"
    # A new run on the default map replaces the entry whole.
    bn.write_package_data(path, _result("head-povilaitis",
                                        {"head2010": 0.2, "povilaitis2018": 0.08}), None)
    again = json.loads(path.read_text())["detectors"]["trinary"]["real"]
    assert again["landmark"]["head2010"]["k_radius"] == 0.2 and "lu1319381" not in again["landmark"]
