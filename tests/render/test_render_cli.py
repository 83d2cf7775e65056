import json

import cv2
import numpy as np

from lunanet.cli import main


def test_render_command_writes_frame_mask_sheet_and_json(tmp_path, capsys):
    out, mask, sheet, js = (tmp_path / n for n in ("f.png", "m.png", "s.png", "r.json"))
    rc = main([
        "render", "--lat", "-20", "--lon", "10", "--alt-km", "100", "--sun-el", "25",
        "--sun-az", "120", "--brightness", "1.0", "--seed", "3", "--out", str(out),
        "--mask", str(mask), "--sheet", str(sheet), "--json", str(js), "--world", "synthetic",
    ])
    assert rc == 0
    payload = json.loads(js.read_text())
    for key in ("width", "height", "visible_catalog_craters", "render_ms"):
        assert key in payload
    assert payload["width"] == 256 and payload["height"] == 256
    assert payload["visible_catalog_craters"] > 5 and payload["render_ms"] > 0
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (256, 256) and img.dtype == np.uint8
    m = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(m)) == {0, 255}
    sh = cv2.imread(str(sheet), cv2.IMREAD_COLOR)
    assert sh.shape[0] == 512 and sh.shape[1] > 3 * 512
    assert "catalog craters" in capsys.readouterr().out


def test_render_command_quiet_and_heading(tmp_path, capsys):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert main(["render", "--lat", "0", "--lon", "0", "--out", str(a), "--quiet",
                 "--world", "synthetic"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["render", "--lat", "0", "--lon", "0", "--heading", "0", "--out", str(b),
                 "--quiet", "--world", "synthetic"]) == 0
    ia = cv2.imread(str(a), cv2.IMREAD_UNCHANGED).astype(float)
    ib = cv2.imread(str(b), cv2.IMREAD_UNCHANGED).astype(float)
    # Image x to the north instead of east: the frame is the same scene, turned a quarter.
    turned = np.rot90(ib, 1)  # b has x north, y east -> rotate to x east, y south
    c_same = np.corrcoef(ia.ravel(), turned.ravel())[0, 1]
    c_none = np.corrcoef(ia.ravel(), ib.ravel())[0, 1]
    assert c_same > 0.8 and c_same > c_none + 0.2


def test_render_command_bad_input_is_one_line_exit_2(tmp_path, capsys):
    cases = [
        ["--sun-el", "0"],
        ["--sun-el", "100"],
        ["--brightness", "-1"],
        ["--alt-km", "-5"],
        ["--mask-source", "nope"],
    ]
    for extra in cases:
        rc = main(["render", "--lat", "0", "--lon", "0", "--out", str(tmp_path / "x.png"),
                   "--world", "synthetic", *extra])
        err = capsys.readouterr().err.strip()
        assert rc == 2, extra
        assert err.startswith("error:") and "\n" not in err, err
    rc = main(["render", "--lat", "0", "--lon", "0", "--out", str(tmp_path / "x.jpg"),
               "--world", "synthetic"])
    assert rc == 2 and ".png" in capsys.readouterr().err
