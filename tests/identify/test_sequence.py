"""Multi-frame confirmation (lunanet.identify.confirm_track) on a sparse synthetic track."""

from __future__ import annotations

import numpy as np
import pytest
from identify_frames import frame_detections, make_catalog, nadir_pose_at

from lunanet import camera as cm
from lunanet import moon
from lunanet.catalog import CraterCatalog
from lunanet.errors import ConfigError, GeometryError
from lunanet.identify import (
    Hypothesis,
    IdentifyConfig,
    SequenceConfig,
    SequenceFix,
    confirm_track,
    identify_craters,
    load_index,
)

CAMERA = cm.Camera()
ALT_M = 100e3
DT_S = 10.0
STEP_DEG = 0.5  # ground track per frame (~15 km, 1.5 km/s at 10 s)
N_FRAMES = 12
LON0 = 30.0


def _track_craters(periodic: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Craters along the equator every ~50 km, 2 or 3 in a frame at a time, a new one every
    few frames; ``periodic``: a regular chain (alternately 20 km north and south, diameters
    repeating) whose stretches look alike."""
    k = np.arange(14)
    if periodic:
        return np.where(k % 2 == 0, 0.66, -0.66), LON0 - 3.0 + k * 1.65, 10.0 + (k * 7) % 9
    rng = np.random.default_rng(3)
    lon = LON0 - 3.0 + np.cumsum(rng.uniform(1.35, 1.95, 14)) - 1.65
    lat = rng.uniform(0.3, 0.9, 14) * np.where(k % 2 == 0, 1.0, -1.0)
    return lat, lon, rng.uniform(9.0, 20.0, 14)


def _catalog(with_track: bool, periodic: bool = False) -> CraterCatalog:
    """A background catalog with a clear corridor around the track (+ the track craters)."""
    bg = make_catalog(11)
    keep = ~((np.abs(bg.lat_deg) < 3.5) & (bg.lon_deg > LON0 - 6) & (bg.lon_deg < LON0 + 14))
    lat, lon, diam = bg.lat_deg[keep], bg.lon_deg[keep], bg.diameter_km[keep]
    if with_track:
        tl, tn, td = _track_craters(periodic)
        lat, lon, diam = np.r_[lat, tl], np.r_[lon, tn], np.r_[diam, td]
    n = len(lat)
    return CraterCatalog(lat, lon, diam, np.ones(n, dtype=np.int8), np.array([""] * n))


@pytest.fixture(scope="module")
def track_world(tmp_path_factory):
    cat = _catalog(True)
    index = load_index(cat, cache_dir=tmp_path_factory.mktemp("seq-index"))
    poses = [nadir_pose_at(0.0, LON0 + STEP_DEG * k, ALT_M, 0.0) for k in range(N_FRAMES)]
    frames = [frame_detections(cat, CAMERA, p, seed=k) for k, p in enumerate(poses)]
    return cat, index, poses, frames


def _offsets(poses):
    """What a perfect IMU explains: ``p_k - p_0 - v0 t_k`` for one fixed ``v0``."""
    p = np.array([q.position for q in poses])
    t = DT_S * np.arange(len(p))
    v0 = (p[-1] - p[0]) / t[-1]
    return p - p[0] - v0 * t[:, None], t


def _sequence(index, poses, frames):
    off, t = _offsets(poses)
    cfg = IdentifyConfig(keep_hypotheses_min_verified=3)
    fixes, single = [], []
    for k, (pose, (det, _ids)) in enumerate(zip(poses, frames, strict=True)):
        ident = identify_craters(det, CAMERA, altitude_m=ALT_M + 800.0, attitude=pose.R,
                                 index=index, config=cfg)
        single.append(ident)
        fixes += [SequenceFix(k, float(t[k]), off[k], h) for h in ident.hypotheses]
    return fixes, single


def test_sparse_track_confirmed_over_several_frames(track_world) -> None:
    cat, index, poses, frames = track_world
    assert max(len(d) for d, _ in frames) <= 3  # never 4 catalog craters in one frame
    fixes, single = _sequence(index, poses, frames)
    assert all(s.refused for s in single)  # the single-frame identifier cannot acquire
    # ... and keeping the hypotheses did not change its decisions
    plain = identify_craters(frames[3][0], CAMERA, altitude_m=ALT_M + 800.0,
                             attitude=poses[3].R, index=index)
    assert plain.refused == single[3].refused and plain.hypotheses == ()
    assert plain.reason == single[3].reason
    res = confirm_track(fixes)
    assert res.accepted, res.reason
    assert res.n_distinct >= 4 and len(res.fixes) >= 3
    assert res.frames[-1] - res.frames[0] >= 6
    for f in res.fixes:
        truth = set(frames[f.frame][1].tolist())
        assert set(f.hypothesis.catalog_ids.tolist()) <= truth  # right craters
        assert np.linalg.norm(f.hypothesis.position_m - poses[f.frame].position) < 1500.0
    # Fewer frames than the span needs: refused.
    early = [f for f in fixes if f.frame <= 4]
    assert not confirm_track(early).accepted


def test_track_of_craters_not_in_the_catalog_refused(track_world, tmp_path) -> None:
    _cat, _index, poses, frames = track_world
    other = _catalog(False)  # the same background, without the track's craters
    index = load_index(other, cache_dir=tmp_path)
    fixes, single = _sequence(index, poses, frames)
    assert all(s.refused for s in single)
    res = confirm_track(fixes)
    assert not res.accepted


def _hyp(p, ids, prominent=(0, 0), sigma=200.0):
    return Hypothesis(np.asarray(p, float), np.eye(3) * sigma**2, np.eye(3),
                      np.arange(len(ids)), np.asarray(ids), len(ids), 0.5, *prominent)


def _line(n, ids_of, prominent=(0, 0), speed=1600.0, seed=0):
    rng = np.random.default_rng(seed)
    p0 = moon.latlon_to_vector(0.1, 0.5, ALT_M)
    v = np.array([0.0, 0.0, speed])
    return [SequenceFix(k, 2.5 * k, np.zeros(3),
                        _hyp(p0 + v * 2.5 * k + rng.normal(0, 100, 3), ids_of(k), prominent))
            for k in range(n)]


def test_the_same_three_craters_carried_along_are_refused() -> None:
    # A chance 3-crater match moves with the camera and keeps naming the same craters.
    res = confirm_track(_line(10, lambda k: [7, 8, 9]))
    assert not res.accepted and res.n_distinct == 3 and "distinct" in res.reason
    ok = confirm_track(_line(10, lambda k: [7 + k // 3, 8 + k // 3, 9 + k // 3]))
    assert ok.accepted and ok.n_distinct >= 4


def test_negative_evidence_and_implausible_speed_refused() -> None:
    ids = lambda k: [7 + k // 3, 8 + k // 3, 9 + k // 3]  # noqa: E731
    res = confirm_track(_line(10, ids, prominent=(8, 3)))
    assert not res.accepted and "prominent" in res.reason
    res = confirm_track(_line(10, ids, speed=9000.0))
    assert not res.accepted


def test_ambiguous_tracks_refused() -> None:
    ids = lambda k: [7 + k // 3, 8 + k // 3, 9 + k // 3]  # noqa: E731
    a = _line(10, ids)
    b = [SequenceFix(f.frame, f.t_s, f.offset_m,
                     _hyp(f.hypothesis.position_m + 300e3, [100 + k for k in ids(f.frame)]))
         for f in a]
    res = confirm_track(a + b)
    assert not res.accepted and "ambiguous" in res.reason


def test_bad_inputs_raise() -> None:
    with pytest.raises(ConfigError):
        SequenceConfig(min_distinct=2)
    with pytest.raises(ConfigError):
        SequenceConfig(gate_probability=1.0)
    with pytest.raises(ConfigError):
        IdentifyConfig(keep_hypotheses_min_verified=2)
    with pytest.raises(GeometryError):
        confirm_track([object()])
    with pytest.raises(ConfigError):
        confirm_track([], config=object())
    assert not confirm_track([]).accepted


def test_periodic_chain_is_ambiguous(tmp_path) -> None:
    # A regular chain: a stretch 4 craters ahead looks the same and moves the same way, so a
    # second track names about as many distinct craters: refused.
    cat = _catalog(True, periodic=True)
    index = load_index(cat, cache_dir=tmp_path)
    poses = [nadir_pose_at(0.0, LON0 + STEP_DEG * k, ALT_M, 0.0) for k in range(N_FRAMES)]
    frames = [frame_detections(cat, CAMERA, p, seed=k) for k, p in enumerate(poses)]
    fixes, _ = _sequence(index, poses, frames)
    res = confirm_track([f for f in fixes if f.frame <= 8])
    assert not res.accepted and "ambiguous" in res.reason
    # All 12 frames: the true track has the most consistent fixes, but a track joining poses
    # of look-alike stretches (frames 0, 5, 10) names more distinct craters: still refused.
    res = confirm_track(fixes)
    assert not res.accepted and "ambiguous" in res.reason
    assert len(res.fixes) >= 8
    for f in res.fixes:  # the best track is the true one
        assert np.linalg.norm(f.hypothesis.position_m - poses[f.frame].position) < 1500.0
