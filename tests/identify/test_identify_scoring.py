"""Scoring of one frame's identification (lunanet.sim.evaluate_identification)."""

from __future__ import annotations

import numpy as np

from lunanet import camera as cm
from lunanet import moon
from lunanet.identify import Identification
from lunanet.sim.evaluate_identification import score_identification
from lunanet.sim.truth import MatchFrame


def _frame() -> MatchFrame:
    p = moon.latlon_to_vector(0.0, 0.5, 100e3)
    pose = cm.nadir_pose(p, np.array([0.0, 0.0, 1600.0]))
    ell = np.array([[50.0, 50.0, 6.0, 6.0, 0.0], [150.0, 80.0, 8.0, 7.0, 0.0]])
    return MatchFrame(pose, ell, np.array([10, 11]))


def _ident(frame: MatchFrame, det_idx, cat_ids, offset_m: float, refused: bool = False):
    det = np.array([[50.2, 50.1, 6.0, 6.0, 0.0], [150.0, 80.0, 8.0, 7.0, 0.0],
                    [20.0, 200.0, 5.0, 5.0, 0.0]])
    pos = None if refused else frame.pose.position + np.array([offset_m, 0.0, 0.0])
    return Identification(refused, "x" if refused else "", np.array(det_idx, dtype=int),
                          np.array(cat_ids, dtype=int), pos, None, None, 0.9, len(det_idx),
                          1.0, detections=det)


def test_correct_wrong_refused() -> None:
    fr = _frame()
    truth = np.array([10, 11, -2])
    ok = score_identification(_ident(fr, [0, 1], [10, 11], 300.0), truth, fr)
    assert ok["correct"] and not ok["wrong"] and ok["n_identity_right"] == 2
    far = score_identification(_ident(fr, [0, 1], [10, 11], 8000.0), truth, fr)
    assert far["wrong"] and not far["correct"]
    bad_ids = score_identification(_ident(fr, [0, 1, 2], [11, 10, 12], 100.0), truth, fr)
    assert bad_ids["wrong"] and bad_ids["n_identity_right"] == 0
    ref = score_identification(_ident(fr, [], [], 0.0, refused=True), truth, fr)
    assert ref["refused"] and not ref["correct"] and not ref["wrong"]
