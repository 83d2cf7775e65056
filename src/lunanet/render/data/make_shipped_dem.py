"""Cut the DEM region shipped in the package from the GLD100 64 px/deg band files.

Usage (from the repository root; about 10 s)::

    python src/lunanet/render/data/make_shipped_dem.py /path/to/gld100_dem

writes ``src/lunanet/render/data/gld100_64ppd_S14_N18_W030_E002.tif``: latitudes 14S-18N,
longitudes 30W-2E (:data:`lunanet.render.dem.SHIPPED_REGION_BOUNDS_DEG`), 2048 x 2048 int16
pixels copied without change (no resampling), same pixel grid and georeference as the band
files (pixel-is-area, corners on multiples of 1/64 deg, IAU 2015 Moon sphere), ZSTD level 19
with horizontal differencing, 512 x 512 tiles (3.96 MB; 256-px tiles give 4.08 MB). The region
crosses the W090_E000 / E000_E090 file seam at 0 deg, so the cut is read through
:class:`lunanet.render.dem.Dem`, whose samples at pixel centres are the stored values; the
script checks that they are whole metres and reads the written file back.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

from lunanet.render import mosaic
from lunanet.render.dem import SHIPPED_REGION_BOUNDS_DEG, SHIPPED_REGION_FILE, Dem

PPD = 64


def _centres() -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude of every pixel centre of the region, deg, shape (H, W)."""
    lat_min, lat_max, lon_min, lon_max = SHIPPED_REGION_BOUNDS_DEG
    rows = np.arange(int(round((lat_max - lat_min) * PPD)))
    cols = np.arange(int(round((lon_max - lon_min) * PPD)))
    return np.meshgrid(lat_max - (rows + 0.5) / PPD, lon_min + (cols + 0.5) / PPD, indexing="ij")


def cut(src_dir: Path) -> np.ndarray:
    """The region's pixels (int16, row 0 north) from the band files in ``src_dir``."""
    files = sorted(src_dir.glob("gld100_64ppd_S50_N50_*.tif"))
    if len(files) != 4:
        sys.exit(f"expected the 4 gld100_64ppd_S50_N50_*.tif band files in {src_dir}")
    dem = Dem(files)
    h = dem.heights_m(*_centres())
    if not np.all(np.isfinite(h)) or not np.array_equal(h, np.round(h)):
        sys.exit("samples at pixel centres are not the stored whole metres: georeference bug")
    return h.astype(np.int16)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("src_dir", type=Path, help="folder with the gld100_64ppd_S50_N50_*.tif")
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parent / SHIPPED_REGION_FILE)
    args = ap.parse_args(argv)
    a = cut(args.src_dir)
    lat_min, lat_max, lon_min, lon_max = SHIPPED_REGION_BOUNDS_DEG
    mosaic.write_dem_geotiff(
        args.out, a, lat_max_deg=lat_max, lon_min_deg=lon_min, deg_per_px=1.0 / PPD,
        block_px=512, zstd_level=19,
        tags={
            "SOURCE_PRODUCT": "WAC_GLD100_E000N1800_064P (LROC WAC GLD100 v1.2, 64 pixels/degree)",
            "HEIGHT_DATUM": "metres above a sphere of radius 1737400 m",
            "EXTENT": f"lat {lat_min:g}..{lat_max:g} N, lon {lon_min:g}..{lon_max:g} E",
            "CREDIT": "NASA/GSFC/Arizona State University; Scholten et al. (2012) JGR 117 E00H17",
        },
    )
    back = Dem([args.out]).heights_m(*_centres())
    assert np.array_equal(back, a.astype(np.float32)), "read-back differs"
    digest = hashlib.sha256(a.astype("<i2").tobytes()).hexdigest()
    print(f"{args.out}: {a.shape[0]} x {a.shape[1]} px, {args.out.stat().st_size:,} bytes, "
          f"heights {a.min()}..{a.max()} m, pixel SHA-256 {digest}")


if __name__ == "__main__":
    main()
