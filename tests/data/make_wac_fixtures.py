"""Make ``wac_val_tiles.npz``: three real LROC WAC tiles of the validation region with truth.

The tiles are orthographic 256x256 frames at the native 1,895 m/px cut from the project's WAC
mosaic (validation region 80W-50W; public-domain NASA/GSFC/ASU imagery with USGS processing,
see ``shared/data/real/README.md``), with the Head 2010 + Povilaitis 2018 rims inside them.
The regression test of the shipped LunaNet weights reads them; nothing is trained or tuned on
them (the validation region chooses thresholds, these three tiles only hold measured floors).

Run from the repository root: ``python tests/data/make_wac_fixtures.py /path/to/shared/data/real``.
"""

import sys
from pathlib import Path

import numpy as np

from lunanet.catalog import load_catalog
from lunanet.render.imagery import wac_frame, wac_tile_centres

CENTRES = ((-8.0, -65.0), (0.0, -65.0), (8.0, -65.0))


def main(real_dir: str) -> None:
    cat = load_catalog()
    frames = [wac_frame("val", lat, lon, catalog=cat, real_dir=real_dir) for lat, lon in CENTRES]
    assert all(c in wac_tile_centres("val") for c in CENTRES)
    out = Path(__file__).with_name("wac_val_tiles.npz")
    np.savez_compressed(
        out,
        images=np.stack([f.image for f in frames]),
        truth=np.concatenate([f.truth for f in frames]),
        catalog_id=np.concatenate([f.catalog_id for f in frames]),
        offsets=np.cumsum([0] + [len(f.truth) for f in frames]),
        centres_deg=np.array(CENTRES),
        gsd_m=np.array([f.gsd_m for f in frames]),
    )
    print(out, out.stat().st_size, "bytes", [len(f.truth) for f in frames], "true rims")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/real")
