"""Make docs/contact_sheet.png (simulated frames) or docs/contact_sheet_real.png (likeness).

Run from the repository root with the catalogs available (``LUNANET_DATA_DIR``)::

    python docs/make_contact_sheet.py [--out docs/contact_sheet.png]
    python docs/make_contact_sheet.py --real [--real-dir ../shared/data/real]

Synthetic sheet: rows are places (mare, highlands, large complex craters); columns are sun
elevations 10, 30 and 60 degrees (sun from the east, image x to the east, 100 km altitude,
brightness 1), then the ring mask and the truth ellipses of the 30-degree frame (catalogued
craters in orange, background craters in cyan).

Real sheet (``--real``; needs the WAC mosaic and the GLD100 DEM): rows are places in the WAC
train and validation regions; columns are the real LROC WAC mosaic, the real-terrain world and
the synthetic world at the same place, scale (1,895 m/px, 128 x 128 px = 243 km, north up) and
sun (from the west, ``benchmarks.bench_likeness.SUN_ELEVATION_DEG``), made exactly as
``benchmarks/bench_likeness.py`` measures them, then the three histograms of standardised
intensity and the three radially averaged power spectra, with the likeness measures in the
titles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from lunanet.camera import Camera
from lunanet.render import Sun, pose_over, render_frame

PLACES = (
    ("Mare Tranquillitatis", 5.0, 27.0),
    ("Southern highlands", -20.0, 10.0),
    ("Far-side highlands", 20.0, 170.0),
    ("Copernicus (93 km, on mare)", 9.6, -20.1),
    ("Tycho (85 km)", -43.3, -11.3),
)
ELEVATIONS = (10.0, 30.0, 60.0)
SUN_AZIMUTH = 90.0

#: Places of the real sheet: (name, WAC region, lat, lon), deg.
REAL_PLACES = (
    ("Copernicus (93 km), Mare Insularum", "train", 9.6, -20.1),
    ("Ptolemaeus, central highlands", "train", -9.3, -1.9),
    ("Southern highlands", "train", -20.0, 10.0),
    ("Theophilus, Mare Nectaris", "train", -11.4, 26.3),
    ("Mare Crisium", "train", 17.0, 59.1),
    ("Grimaldi, Oceanus Procellarum", "val", -5.2, -68.3),
)
_REAL_COLOURS = {"wac": "black", "real": "tab:orange", "synthetic": "tab:blue"}


def draw_truth(image: np.ndarray, ellipses: np.ndarray, catalog_id: np.ndarray) -> np.ndarray:
    """RGB copy of ``image`` with the truth ellipses drawn (sub-pixel, anti-aliased)."""
    rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    up = 2
    rgb = cv2.resize(rgb, None, fx=up, fy=up, interpolation=cv2.INTER_NEAREST)
    for (x, y, a, b, t), cid in zip(ellipses, catalog_id, strict=True):
        color = (255, 150, 0) if cid >= 0 else (0, 220, 255)
        cv2.ellipse(
            rgb, (int(round((x + 0.5) * up * 16 - 8)), int(round((y + 0.5) * up * 16 - 8))),
            (int(round(a * up * 16)), int(round(b * up * 16))), float(np.degrees(t)), 0, 360,
            color, 1, cv2.LINE_AA, 4,
        )
    return rgb


def real_sheet(out: Path, real_dir: Path, dem_dir: Path | None = None) -> None:
    """Write the WAC | real-terrain | synthetic sheet with histograms, spectra and measures."""
    import matplotlib.pyplot as plt

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the benchmarks package
    from benchmarks import bench_likeness as bl

    from benchmarks.likeness import radial_power_spectrum, standardise
    from lunanet.world import make_world

    worlds = {"real": make_world("real", seed=0, dem_dir=dem_dir or real_dir / "gld100_dem"),
              "synthetic": make_world("synthetic", seed=0)}
    el = bl.SUN_ELEVATION_DEG
    edges = np.linspace(-4.0, 4.0, 65)
    fig, axes = plt.subplots(
        len(REAL_PLACES), 5, figsize=(15.5, 3.2 * len(REAL_PLACES)), dpi=100,
        gridspec_kw={"wspace": 0.22, "hspace": 0.38, "width_ratios": [1, 1, 1, 1.15, 1.15],
                     "top": 0.94, "bottom": 0.03, "left": 0.02, "right": 0.99},
    )
    for r, (name, split, lat, lon) in enumerate(REAL_PLACES):
        bl.check_place(split, lat, lon)
        fr = bl.place_frames(split, lat, lon, el, worlds, real_dir=real_dir)
        imgs = {"wac": fr.wac, "real": fr.real, "synthetic": fr.synthetic}
        for c, key in enumerate(imgs):
            ax = axes[r, c]
            ax.imshow(standardise(imgs[key]), cmap="gray", vmin=-3, vmax=3,
                      interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if key == "wac":
                title = f"{name}\nLROC WAC mosaic ({split}, {lat:+.1f}, {lon:+.1f})"
            else:
                m = bl.measures(imgs[key], fr.wac)
                title = (f"{key}-{'terrain' if key == 'real' else 'world'} render\n"
                         f"W1 {m['wasserstein_sd']:.3f} sd, spectrum {m['spectrum_db']:.1f} dB")
            ax.set_title(title, fontsize=8, loc="left")
        hax, sax = axes[r, 3], axes[r, 4]
        for key, img in imgs.items():
            z = np.clip(standardise(img), edges[0], edges[-1])
            hax.hist(z.ravel(), bins=edges, density=True, histtype="step",
                     color=_REAL_COLOURS[key], label=key, lw=1.2)
            sp = radial_power_spectrum(img)
            sax.plot(sp.freq_cyc_px[1:], 10.0 * np.log10(sp.power[1:]), color=_REAL_COLOURS[key],
                     label=key, lw=1.2)
        hax.set_title(f"histogram of standardised intensity\n(sun {el:g} deg, azimuth "
                      f"{fr.sun.azimuth_deg:.0f} deg)", fontsize=8, loc="left")
        sax.set_title("radially averaged power spectrum, dB\n(standardised, Hann window)",
                      fontsize=8, loc="left")
        hax.tick_params(labelsize=7)
        sax.tick_params(labelsize=7)
        sax.set_xlim(0.0, 0.5)
        sax.grid(alpha=0.3)
        if r == len(REAL_PLACES) - 1:
            hax.set_xlabel("sd from the mean", fontsize=7)
            sax.set_xlabel("spatial frequency, cycles / px (0.5: 3.8 km wavelength)", fontsize=7)
        if r == 0:
            hax.legend(fontsize=7, frameon=False)
    fig.suptitle(
        "Real LROC WAC mosaic | real-terrain world (GLD100) | synthetic world, same place, scale "
        f"and sun: 128 x 128 px at 1,895 m/px (243 km, north up), sun {el:g} deg from the west\n"
        f"renders {bl.FINE}x finer, point-sampled like the mosaic; each image shown "
        "standardised (-3..+3 sd); W1 and spectrum: distance to the WAC (lower is closer; "
        "benchmarks/bench_likeness.py)", fontsize=10,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="default: docs/contact_sheet.png, with --real contact_sheet_real.png")
    ap.add_argument("--alt-km", type=float, default=100.0)
    ap.add_argument("--real", action="store_true",
                    help="the WAC | real-terrain | synthetic likeness sheet")
    ap.add_argument("--real-dir", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared" / "data" / "real")
    ap.add_argument("--dem-dir", type=Path, default=None,
                    help="GLD100 folder (default: REAL_DIR/gld100_dem)")
    args = ap.parse_args(argv)
    if args.real:
        real_sheet(args.out or Path(__file__).with_name("contact_sheet_real.png"),
                   args.real_dir, args.dem_dir)
        return
    if args.out is None:
        args.out = Path(__file__).with_name("contact_sheet.png")
    cam = Camera()
    ncol = len(ELEVATIONS) + 2
    fig, axes = plt.subplots(
        len(PLACES), ncol, figsize=(2.6 * ncol, 2.75 * len(PLACES)), dpi=110,
        gridspec_kw={"wspace": 0.03, "hspace": 0.25},
    )
    for r, (name, lat, lon) in enumerate(PLACES):
        pose = pose_over(lat, lon, args.alt_km)
        frames = {el: render_frame(pose, cam, Sun(el, SUN_AZIMUTH), 1.0, 0) for el in ELEVATIONS}
        for c, el in enumerate(ELEVATIONS):
            ax = axes[r, c]
            ax.imshow(frames[el].image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            ax.set_title(f"{name}\nsun {el:.0f} deg" if c == 0 else f"sun {el:.0f} deg",
                         fontsize=7, loc="left")
        f30 = frames[30.0]
        axes[r, -2].imshow(f30.mask, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        axes[r, -2].set_title(f"mask ({int(f30.mask.sum())} px)", fontsize=7, loc="left")
        axes[r, -1].imshow(draw_truth(f30.image, f30.truth.ellipses, f30.truth.catalog_id))
        axes[r, -1].set_title(
            f"truth: {f30.truth.n_catalog} catalog, {len(f30.truth) - f30.truth.n_catalog} bg",
            fontsize=7, loc="left",
        )
        for ax in axes[r]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(
        f"LunaNet simulated frames: 256 x 256 px, 70 deg FOV, {args.alt_km:.0f} km altitude "
        f"(~{cam.ground_sample_m(args.alt_km * 1e3):.0f} m/px), sun from the east (image +x)",
        fontsize=9,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, bbox_inches="tight")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
