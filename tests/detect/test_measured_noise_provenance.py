"""The shipped noise model belongs to the shipped weights: re-exporting weights without
re-measuring their noise (``benchmarks/bench_noise_model.py --package-data``) must fail here."""

from __future__ import annotations

import json
from importlib.resources import files

from lunanet.detect.lunanet import DEFAULT_WEIGHTS, checksum_path
from lunanet.detect.registry import MEASURED_NOISE_FILE


def test_lunanet_noise_was_measured_with_the_shipped_weights():
    table = json.loads(files("lunanet.detect").joinpath("weights", MEASURED_NOISE_FILE)
                       .read_text())
    shipped = json.loads(checksum_path(DEFAULT_WEIGHTS).read_text())["sha256"]
    entries = table["detectors"]["lunanet"]
    assert set(entries) == {"real", "synthetic", "wac"}
    for world, entry in entries.items():
        prov = entry["provenance"]
        assert prov["weights_sha256"] == shipped, (world, prov["weights_sha256"])
        # never measured on held-out or test frames (the wac world: its WAC training region)
        assert prov["region"] == ("wac-train" if world == "wac" else "train")
