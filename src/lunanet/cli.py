"""The ``lunanet`` command. Parses arguments and calls library functions; no logic lives here.

Every computing command takes ``--json PATH`` and ``--quiet``. Errors raised on purpose
(:class:`lunanet.errors.LunaNetError`) are printed as one line and exit with status 2. Every
output (``--json``, ``--overlay``, ``--out``, ``--plot``, ``--mask``, ``--sheet``) is checked
before the command's work starts and written atomically (:mod:`lunanet.outputs`): never over
an input, a link, a folder or a device.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

import lunanet
from lunanet.detect.truth import TRUTH_NOISE_PX
from lunanet.errors import ConfigError, LunaNetError
from lunanet.orbit import DEFAULT_ALT_KM


def _flags_take_no_value(params: list[Any]) -> list[Any]:
    """Show boolean flags (``--quiet``, ``--help``, ...) in ``--help`` with no value type:
    typer writes ``<bool>`` beside them, which reads as if they took a value (they take
    none: ``--quiet``, not ``--quiet true``)."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""
    return params


class _Command(TyperCommand):
    def get_params(self, ctx: Any) -> list[Any]:
        return _flags_take_no_value(super().get_params(ctx))


class _Group(TyperGroup):
    def get_params(self, ctx: Any) -> list[Any]:
        return _flags_take_no_value(super().get_params(ctx))


class _App(typer.Typer):
    """A typer app whose commands and groups show flags as flags (:func:`_flags_take_no_value`)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(cls=_Group, **kwargs)

    def command(self, *args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("cls", _Command)
        return super().command(*args, **kwargs)


app = _App(
    name="lunanet",
    help="LunaNet TRN: crater-based lunar terrain relative navigation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
catalog_app = _App(help="Crater catalogs.", no_args_is_help=True)
app.add_typer(catalog_app, name="catalog")

JsonOpt = typer.Option(None, "--json", help="Write machine-readable results to this file.")
QuietOpt = typer.Option(False, "--quiet", help="No progress bar and no table.")
DataDirOpt = typer.Option(None, "--data-dir", help="Folder holding the catalog CSV files.")
FlipsOpt = typer.Option(None, "--flips", help="LunaNet test-time flip averaging: 1, 2, 4 or 8 "
                        "network passes per image (default: the detector's).")
WorldOpt = typer.Option("real", "--world", help="real (GLD100 terrain: the DEM must cover "
                        "the place) or synthetic (catalog craters perturbed, fast).")
WacWorldOpt = typer.Option("real", "--world", help="real (GLD100 terrain: the DEM must cover "
                           "the place), synthetic (catalog craters perturbed, fast) or wac "
                           "(real pixels: the LROC WAC mosaic on the GLD100 terrain, over the "
                           "WAC test strip; evaluation only).")
WacDirOpt = typer.Option(None, "--wac-dir", help="wac world: folder of the LROC WAC mosaic "
                         "GeoTIFFs (default: $LUNANET_WAC_DIR, then the user cache).")
TrackRegionOpt = typer.Option(None, "--track-region", help="wac world: the WAC region the "
                              "tracks stay in: test (80-100 E, evaluation only), val (80-50 W) "
                              "or train (50 W-80 E); default: the config's [world] "
                              "track_region, else test.")
DemDirOpt = typer.Option(None, "--dem-dir", help="Real world: DEM GeoTIFF or folder "
                         "(default: $LUNANET_DEM_DIR, the user cache, the region shipped in "
                         "the package).")
MapOpt = typer.Option("head-povilaitis", "--map", help="Crater map: head-povilaitis (Head "
                      "2010 + Povilaitis 2018), lu1319381 (dense, DEM-fitted, >= 1 km; only "
                      "where its tiles exist) or auto (LU1319381 where it covers, the others "
                      "elsewhere).")
ConfigMapOpt = typer.Option(None, "--map", help="Crater map: head-povilaitis, lu1319381 or "
                            "auto (default: the config's [map], else head-povilaitis).")
TrajectoryOpt = typer.Option(None, "--trajectory", help="orbit (near-circular, the default) "
                             "or descent (100 x 20 km descent ellipse, the last frames before "
                             "periapsis over the S15_N00_W015_E000 256 px/deg block; default "
                             "240 frames); default: the config's [trajectory], else orbit.")
AttNoiseOpt = typer.Option(None, "--attitude-noise-deg", help="Star tracker white noise, "
                           "1-sigma per axis, deg (0.01 with --star-tracker); turns the star "
                           "tracker on. Default: the config's [attitude], else exact attitude.")
AttBiasOpt = typer.Option(None, "--attitude-bias-deg", help="Star tracker bias, 1-sigma per "
                          "axis, one draw per trajectory, deg (0.02 with --star-tracker); "
                          "turns the star tracker on.")
StarTrackerOpt = typer.Option(None, "--star-tracker/--exact-attitude", help="Attitude from a "
                              "star tracker (noise 0.01 deg, bias 0.02 deg unless given) or "
                              "exact; default: the config's [attitude], else exact.")
OffNadirOpt = typer.Option(None, "--off-nadir-deg", help="Camera tilt from nadir, deg, 0 to 45 "
                           "(known to the navigator with the attitude); default: the "
                           "config's [camera], else 0 (nadir).")
OffNadirAzOpt = typer.Option(None, "--off-nadir-azimuth-deg", help="Direction of the tilt, "
                             "deg from the along-track direction towards image +y; default: "
                             "the config's [camera], else 0 (forward).")
TruthNoiseOpt = typer.Option(TRUTH_NOISE_PX, "--truth-noise-px",
                             help="truth detector: centre noise, px.")
TruthFalseOpt = typer.Option(0.2, "--truth-false-fraction", help="truth detector: share of "
                             "injected false rims.")


def write_json(path: Path | None, payload: dict[str, Any], *,
               inputs: tuple[Any, ...] = ()) -> None:
    """Write ``payload`` as the ``--json`` file: checked and atomic (:mod:`lunanet.outputs`)."""
    if path is None:
        return
    from lunanet.outputs import write_json as write

    write(path, payload, option="--json", inputs=inputs)


def preflight(files: dict[str, Any], *, dirs: dict[str, Any] | None = None,
              inputs: tuple[Any, ...] = (), suffixes: dict[str, tuple[str, ...]] | None = None
              ) -> None:
    """Check every output of a command before its work starts (:func:`lunanet.outputs.preflight`):
    none is an input, a link, a folder or a device; each location takes files and has room."""
    from lunanet.outputs import preflight as check

    check(files, dirs=dirs, inputs=inputs, suffixes=suffixes)


def print_table(rows: list[tuple[str, Any]], quiet: bool) -> None:
    if quiet:
        return
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        if isinstance(v, float):
            v = f"{v:.4g}"
        typer.echo(f"{k:<{width}}  {v}")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"lunanet {lunanet.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """LunaNet TRN: crater-based lunar terrain relative navigation."""


@catalog_app.command("info")
def catalog_info(
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
    data_dir: Path | None = DataDirOpt,
) -> None:
    """Counts and coverage of the catalogs found."""
    from lunanet.catalog import load_catalog
    from lunanet.outputs import inputs_in

    preflight({"--json": json_path}, inputs=_catalog_files(data_dir))
    cat = load_catalog(data_dir)
    head = cat.source == 0
    payload = {
        "head2010": cat.count("head2010"),
        "povilaitis2018": cat.count("povilaitis2018"),
        "total": len(cat),
        "data_dir": cat.data_dir,
        "data_source": cat.data_source,
        "head2010_diameter_km": [
            float(cat.diameter_km[head].min()),
            float(cat.diameter_km[head].max()),
        ],
        "povilaitis2018_diameter_km": [
            float(cat.diameter_km[~head].min()),
            float(cat.diameter_km[~head].max()),
        ],
        "povilaitis2018_lat_deg": [
            float(cat.lat_deg[~head].min()),
            float(cat.lat_deg[~head].max()),
        ],
    }
    from lunanet.catalog import load_map

    lu = load_map("lu1319381", data_dir)
    lu_file = lu.map_info["files"]["lu1319381"]
    payload["lu1319381"] = {
        "craters": len(lu),
        "diameter_km": [float(lu.diameter_km.min()), float(lu.diameter_km.max())],
        "path": lu_file["path"], "place": lu_file["place"], "sha256": lu_file["sha256"],
        "extent_deg": lu_file["extent_deg"],
        "coverage": lu.coverage.to_dict(),
        "note": "craters only inside the coverage boxes; elsewhere the map is unknown ground",
    }
    payload["maps"] = {"head-povilaitis": payload["total"], "lu1319381": len(lu),
                       "auto": "LU1319381 inside its boxes, Head 2010 + Povilaitis 2018 outside"}
    write_json(json_path, payload, inputs=tuple(inputs_in(cat.data_dir, *_CATALOG_GLOBS)))
    extent = ("whole catalog" if lu_file["extent_deg"] is None else
              "extract lat {:g}..{:g} lon {:g}..{:g}".format(*lu_file["extent_deg"]))
    print_table(
        [
            ("Head 2010 (>= 20 km)", payload["head2010"]),
            ("Povilaitis 2018 (5-20 km, |lat| <= 60)", payload["povilaitis2018"]),
            ("total (map head-povilaitis)", payload["total"]),
            ("data dir", f"{payload['data_dir']} ({payload['data_source']})"),
            ("LU1319381 (>= 1 km, map lu1319381)", len(lu)),
            ("LU1319381 file", f"{lu_file['path']} ({lu_file['place']}; {extent})"),
            ("LU1319381 coverage", f"{len(lu.coverage.boxes)} boxes: {lu.coverage.describe(2)}"),
        ],
        quiet,
    )


@app.command("doctor")
def doctor_cmd(
    data_dir: Path | None = DataDirOpt,
    dem_dir: Path | None = DemDirOpt,
    weights: Path | None = typer.Option(None, "--weights", help="LunaNet weights file to "
                                        "check (default: the shipped ones)."),
    verify_dem: bool = typer.Option(False, "--verify-dem", help="Also hash the DEM's pixels "
                                    "(about a second per GLD100 file)."),
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Check the installation: catalogs, DEM, weights and their checksums, threads, caches.
    Exit status 2 when a check fails."""
    from lunanet.doctor import check_installation, doctor_payload

    inputs = (*_catalog_files(data_dir), *_dem_files(dem_dir), weights)
    preflight({"--json": json_path}, inputs=inputs)
    checks = check_installation(data_dir=data_dir, dem_dir=dem_dir, weights=weights,
                                verify_dem=verify_dem)
    payload = doctor_payload(checks)
    write_json(json_path, payload, inputs=inputs)
    if not quiet:
        width = max(len(c.name) for c in checks)
        for c in checks:
            typer.echo(f"{c.status:<4}  {c.name:<{width}}  {c.detail}")
    if not payload["ok"]:
        failed = [c.name for c in checks if c.status == "fail"]
        raise LunaNetError(f"{len(failed)} check(s) failed: {', '.join(failed)} ("
                           + ("run without --quiet for details)" if quiet else "see above)"))


@app.command("detect")
def detect_cmd(
    image: Path = typer.Argument(..., help="8-bit or 16-bit grayscale PNG or TIFF."),
    detector: str = typer.Option("lunanet", "--detector", help="lunanet or trinary."),
    overlay: Path | None = typer.Option(None, "--overlay", help="Write the rims drawn on the "
                                        "image to this PNG."),
    weights: Path | None = typer.Option(None, "--weights", help="LunaNet weights file "
                                        "(default: the shipped ones; verified on load)."),
    scales: str | None = typer.Option(None, "--scales", help="LunaNet image-pyramid levels: "
                                      "1 (single scale, default) or 1,0.5,0.25 (better on "
                                      "real imagery with large craters)."),
    flips: int | None = FlipsOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Crater rims in an image, as ellipses (x, y, a, b, theta) in pixels: a table of them,
    largest first, then the count (--json: every ellipse, theta in radians)."""
    from lunanet.detect import detect_file
    from lunanet.outputs import IMAGE_SUFFIXES

    inputs = (image, weights)
    preflight({"--json": json_path, "--overlay": overlay}, inputs=inputs,
              suffixes={"--overlay": IMAGE_SUFFIXES})
    payload = detect_file(image, detector, overlay=overlay, weights=weights,
                          scales=_scales_opt(scales), flips=flips, progress=not quiet)
    write_json(json_path, payload, inputs=inputs)
    if not quiet and payload["detections"]:
        typer.echo("\n".join(detections_table(payload["detections"])) + "\n")
    print_table(
        [
            ("image", payload["image"]),
            ("size", f"{payload['width']}x{payload['height']}"),
            ("detector", payload["detector"]),
            ("detect ms", payload["detect_ms"]),
            ("overlay", payload["overlay"] or "-"),
            ("detections", payload["n_detections"]),
        ],
        quiet,
    )


#: The note under :func:`detections_table`.
DETECTIONS_NOTE = ("largest first; angle: of the major axis, from +x towards +y (down); "
                   "no score column: the detectors report none")


def detections_table(detections: list[dict[str, float]]) -> list[str]:
    """The lines of ``lunanet detect``'s table: a header, one ellipse a row (``#``, centre
    ``x``, ``y``, semi-axes ``a >= b`` px, major-axis angle deg), largest first, and a note
    (:data:`DETECTIONS_NOTE`). ``detections``: the JSON's ``{x, y, a, b, theta}`` records."""
    import math

    order = sorted(detections, key=lambda d: (-d["a"] * d["b"], d["y"], d["x"]))
    lines = [f"{'#':>4}  {'x px':>8}  {'y px':>8}  {'a px':>7}  {'b px':>7}  {'angle deg':>9}"]
    lines += [f"{i:>4}  {d['x']:8.1f}  {d['y']:8.1f}  {d['a']:7.1f}  {d['b']:7.1f}  "
              f"{math.degrees(d['theta']):9.1f}" for i, d in enumerate(order, 1)]
    return [*lines, DETECTIONS_NOTE]


@app.command("train")
def train_cmd(
    out: Path = typer.Option(Path(".train/run"), "--out", help="Folder of the data-set cache, "
                             "checkpoints and logs: new or empty, or this run's own (same "
                             "options: resumed); another run's or other files are refused."),
    frames: int = typer.Option(3000, "--frames", help="Frames to render (train + validation)."),
    steps: int = typer.Option(16000, "--steps", help="Optimiser steps."),
    batch_size: int = typer.Option(8, "--batch-size", help="128x128 crops per step."),
    width: int = typer.Option(16, "--width", help="U-Net filters at the first level."),
    lr: float = typer.Option(1e-3, "--lr", help="Adam learning rate (cosine decay)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the data set and of training."),
    val_every: int = typer.Option(500, "--val-every", help="Validate every N steps."),
    checkpoint_every_s: float = typer.Option(180.0, "--checkpoint-every-s",
                                             help="Seconds between checkpoints."),
    threads: int = typer.Option(2, "--threads", help="Torch threads."),
    max_minutes: float | None = typer.Option(None, "--max-minutes", help="Stop (with a "
                                             "checkpoint) after this wall time; --resume goes on."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/checkpoint.pt "
                                "(refused when there is none)."),
    init_from: Path | None = typer.Option(None, "--init-from", help="Fine-tune: start from "
                                          "this checkpoint's weights (fresh optimiser)."),
    warmup_steps: int = typer.Option(200, "--warmup-steps", help="Linear learning-rate "
                                     "warm-up steps."),
    pos_weight: float = typer.Option(3.0, "--pos-weight", help="Weight of rim pixels in the "
                                     "cross-entropy."),
    synthetic: bool = typer.Option(False, "--synthetic", help="Tiny synthetic frames instead "
                                   "of rendered ones (a smoke run)."),
    export: Path | None = typer.Option(None, "--export", help="Do not train: turn this "
                                       "checkpoint into a weights file (+ .sha256)."),
    weights_out: Path | None = typer.Option(None, "--weights-out", help="With --export "
                                            "(required): the weights file to write; the "
                                            "shipped one only when named."),
    threshold: float | None = typer.Option(None, "--threshold", help="With --export: rim "
                                           "threshold to store (default: calibration.json)."),
    calibrate: Path | None = typer.Option(None, "--calibrate", help="Do not train: redo this "
                                          "checkpoint's threshold calibration with the current "
                                          "post-processing (writes calibration.json)."),
    calibrate_frames: int | None = typer.Option(None, "--calibrate-frames", help="With "
                                                "--calibrate: validation frames to use "
                                                "(default: all)."),
    world: str = typer.Option("synthetic", "--world", help="World of the rendered frames: "
                              "synthetic (default: what the shipped weights were trained on) "
                              "or real (GLD100 terrain; frames kept on the DEM and off the "
                              "test longitudes)."),
    dem_dir: Path | None = DemDirOpt,
    crop_px: int = typer.Option(128, "--crop-px", help="Side of the training crops, px "
                                "(a multiple of 8)."),
    augment: bool = typer.Option(False, "--augment", help="Photometric augmentation (gamma, "
                                 "contrast, blur, noise, hot pixels) of the training crops."),
    wac_frames: int = typer.Option(0, "--wac-frames", help="Real LROC WAC frames of the "
                                   "train region (50W-75E) to add, with catalog ring masks."),
    wac_val_frames: int = typer.Option(0, "--wac-val-frames", help="WAC validation-region "
                                       "frames (80W-50W) to validate and calibrate on."),
    extra_dataset: list[Path] = typer.Option([], "--extra-dataset", help="Another cached "
                                             "data set (.npz) to train on; repeatable."),
    real_dir: Path | None = typer.Option(None, "--real-dir", help="Folder of the real data "
                                         "set (default: $LUNANET_REAL_DIR)."),
    device: str = typer.Option("cpu", "--device", help="cpu, cuda, cuda:N, or auto (a CUDA "
                               "GPU when this torch sees one, else the CPU)."),
    loader_threads: int = typer.Option(0, "--loader-threads", help="Threads drawing the "
                                       "training batches ahead (a GPU needs several); 0 "
                                       "draws them on the training thread."),
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Build the data set and train the LunaNet U-Net (or, with --export, ship a checkpoint)."""
    from lunanet.detect import train as tr

    inputs = (export, calibrate, init_from, *extra_dataset, *_dem_files(dem_dir))
    if export is not None:
        from lunanet.detect.lunanet import checksum_path

        if weights_out is None:  # the shipped weights are never a default output
            raise ConfigError(tr.WEIGHTS_OUT_REQUIRED)
        if threshold is not None and not 0.0 < threshold < 1.0:
            raise ConfigError(f"--threshold must be a number in (0, 1); got {threshold}")
        preflight({"--json": json_path, "--weights-out": weights_out,
                   "--weights-out (.sha256.json)": checksum_path(weights_out)}, inputs=inputs)
    elif calibrate is not None:
        preflight({"--json": json_path,
                   "--calibrate (calibration.json)": calibrate.parent / "calibration.json"},
                  inputs=inputs)
    else:
        preflight({"--json": json_path}, dirs={"--out": out}, inputs=inputs)
    if calibrate is not None:
        payload = tr.recalibrate(calibrate, n_frames=calibrate_frames, progress=not quiet)
        write_json(json_path, payload, inputs=inputs)
        def f3(v: float | None) -> str:
            return "-" if v is None else f"{v:.3f}"

        rows = [(f"threshold {r['threshold']}", f"P {f3(r['precision'])} R {f3(r['recall'])} "
                 f"F1 {f3(r['f1'])}") for r in payload["table"]]
        print_table([*rows, ("best threshold", payload["best_threshold"]),
                     ("frames", payload["n_frames"])], quiet)
        return
    if export is not None:
        payload = tr.export_weights(export, weights_out, threshold=threshold)
        write_json(json_path, payload, inputs=inputs)
        print_table([(k, payload[k]) for k in ("path", "sha256", "threshold", "step",
                                               "n_parameters", "size_bytes")], quiet)
        return
    cfg = tr.TrainConfig(
        out_dir=str(out),
        dataset=tr.DatasetConfig(n_frames=frames, seed=seed, world=_world_kind(world),
                                 dem_dir=None if dem_dir is None else str(dem_dir)),
        width=width, steps=steps, batch_size=batch_size, lr=lr, val_every=val_every,
        lr_min=min(tr.TrainConfig.lr_min, lr),  # the cosine floor never above --lr
        checkpoint_every_s=checkpoint_every_s, threads=threads, seed=seed, synthetic=synthetic,
        warmup_steps=warmup_steps, pos_weight=pos_weight,
        init_from=None if init_from is None else str(init_from),
        crop_px=crop_px, augment=augment, wac_frames=wac_frames, wac_val_frames=wac_val_frames,
        extra_datasets=tuple(str(p) for p in extra_dataset),
        real_dir=None if real_dir is None else str(real_dir),
        device=device, loader_threads=loader_threads,
    )
    try:
        result = tr.train(cfg, resume=resume, progress=not quiet, max_minutes=max_minutes)
    except KeyboardInterrupt as exc:  # say what is saved and where training goes on from
        raise _Interrupted(exc, resume=lambda args: _training_saved(out, args)) from None
    payload = result.to_dict()
    write_json(json_path, payload, inputs=inputs)
    calib = result.calibration or {}
    print_table(
        [
            ("steps", f"{result.step}/{result.steps}"),
            ("parameters", result.n_parameters),
            ("seconds per step", result.seconds_per_step),
            ("training time s", result.elapsed_s),
            ("best validation F1", result.best_val_f1),
            ("calibrated threshold", calib.get("best_threshold", "-")),
            ("checkpoint", result.checkpoint),
            ("best checkpoint", result.best_checkpoint),
        ],
        quiet,
    )


def _training_saved(out: Path, args: list[str]) -> str:
    """What an interrupted ``train`` kept (train saves a checkpoint when interrupted) and the
    command that goes on from it."""
    ck = out / "checkpoint.pt"
    if not ck.is_file():
        return (f"nothing was trained yet (no checkpoint in {out}); run the same command again "
                "to start")
    at = ""
    try:
        import torch

        info = torch.load(ck, map_location="cpu", weights_only=True)
        at = f" (step {int(info['step'])} of {int(info['train_config']['steps'])})"
    except Exception:  # noqa: BLE001 - the step is informative only
        pass
    return (f"the last checkpoint is {ck}{at}; continue with: "
            + _command([*args, *([] if "--resume" in args else ["--resume"])]))


def _scales_opt(text: str | None) -> tuple[float, ...] | None:
    """The ``--scales`` option parsed (:func:`lunanet.detect.lunanet.parse_scales`)."""
    if text is None:
        return None
    from lunanet.detect.lunanet import parse_scales

    return parse_scales(text)


@app.command("evaluate-detector")
def evaluate_detector_cmd(
    detector: str = typer.Option(..., "--detector", help="Detector name (lunanet, trinary)."),
    frames: int = typer.Option(40, "--frames", help="Fresh frames to render and score."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the poses, suns and sensor noise."),
    brightness: float = typer.Option(1.0, "--brightness", help="Scene brightness factor."),
    region: str = typer.Option("held_out", "--region", help="held_out (test places, default), "
                               "train or any."),
    alt_km_min: float = typer.Option(DEFAULT_ALT_KM[0], "--alt-km-min",
                                     help="Lowest altitude, km."),
    alt_km_max: float = typer.Option(DEFAULT_ALT_KM[1], "--alt-km-max",
                                     help="Highest altitude, km."),
    estimate_sun: bool = typer.Option(False, "--estimate-sun", help="Do not give detectors "
                                      "the true sun azimuth; they estimate it."),
    world: str = WorldOpt,
    images: str | None = typer.Option(None, "--images", help="Score on real images instead: "
                                      "wac-test, wac-val, wac-train, nac-test, nac-train, or a "
                                      "folder of GeoTIFFs (--frames, --seed, --region, --alt-km-* "
                                      "then do not apply)."),
    real_dir: Path | None = typer.Option(None, "--real-dir", help="Folder of the real data "
                                         "(wac_mosaic_1900m/, nac_craters/); default "
                                         "$LUNANET_REAL_DIR."),
    stride: int = typer.Option(128, "--stride", help="With --images: spacing of the 256 px "
                               "tiles, px."),
    overlay: Path | None = typer.Option(None, "--overlay", help="With --images: write a PNG "
                                        "sheet of the best and worst tiles."),
    weights: Path | None = typer.Option(None, "--weights", help="LunaNet weights file "
                                        "(default: the shipped ones)."),
    trinary_params: str | None = typer.Option(None, "--trinary-params", help="Trinary "
                                              "parameter set: synthetic (default on simulated "
                                              "frames) or wac (default with --images)."),
    scales: str | None = typer.Option(None, "--scales", help="LunaNet image-pyramid levels: "
                                      "1 (single scale; default on simulated frames) or "
                                      "1,0.5,0.25 (default with --images)."),
    flips: int | None = FlipsOpt,
    map_name: str = MapOpt,
    data_dir: Path | None = DataDirOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Detection quality (precision, recall, F1, errors, speed) on fresh simulated frames,
    or with --images on real LROC images against catalog or label truth."""
    keys = ["detector", "precision", "recall", "f1", "center_error_px", "radius_error_frac",
            "ms_per_frame", "n_detections", "n_true_positives", "n_eligible", "n_eligible_found"]
    from lunanet.outputs import IMAGE_SUFFIXES, inputs_in

    inputs = (weights, *_catalog_files(data_dir),
              *(inputs_in(images, "*.tif", "*.tiff") if images else ()))
    preflight({"--json": json_path, "--overlay": overlay}, inputs=inputs,
              suffixes={"--overlay": IMAGE_SUFFIXES})
    if images is not None:
        from lunanet.catalog import load_catalog
        from lunanet.detect.evaluate_real import evaluate_on_images

        catalog = None if images.startswith("nac-") else load_catalog(data_dir)
        result = evaluate_on_images(detector, images, brightness=brightness, real_dir=real_dir,
                                    catalog=catalog, stride_px=stride, overlay=overlay,
                                    weights=weights, trinary_params=trinary_params,
                                    progress=not quiet, scales=_scales_opt(scales),
                                    flips=flips)
        payload = result.to_dict()
        write_json(json_path, payload, inputs=inputs)
        rows = [(k, "-" if payload[k] is None else payload[k])
                for k in ["images", "n_tiles", "brightness", *keys]]
        rows += [(f"recall r {b['r_min_px']:g}-{b['r_max_px'] or float('inf'):g} px",
                  "-" if b["recall"] is None else f"{b['recall']:.3f} of {b['n_eligible']}")
                 for b in payload["recall_by_radius"]]
        print_table(rows, quiet)
        return
    from lunanet.detect.evaluate import evaluate

    det: Any = detector
    if any(v is not None for v in (weights, trinary_params, scales, flips)):
        from lunanet.detect.evaluate_real import build_detector

        det = build_detector(detector, weights=weights, trinary_params=trinary_params,
                             real_images=False, scales=_scales_opt(scales), flips=flips)
    from lunanet.catalog import DEFAULT_MAP, check_map_name

    frames_world: Any = _world_kind(world)
    if check_map_name(map_name) != DEFAULT_MAP or data_dir is not None:
        from lunanet.world import make_world

        frames_world = make_world(frames_world, map_name=map_name, data_dir=data_dir)
    result = evaluate(det, frames, seed, brightness, region=region,
                      alt_km_range=(alt_km_min, alt_km_max), give_sun=not estimate_sun,
                      progress=not quiet, world=frames_world)
    payload = result.to_dict()
    write_json(json_path, payload, inputs=inputs)
    print_table([(k, "-" if payload[k] is None else payload[k])
                 for k in [*keys, "precision_catalog_sized"]], quiet)


@app.command("tune-trinary")
def tune_trinary_cmd(
    frames: int = typer.Option(40, "--frames", help="Training frames (region train)."),
    seed: int | None = typer.Option(None, "--seed", min=0, help="Seed of the tuning frames "
                                    "(default: the documented one)."),
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """The trinary detector's parameter search at standard brightness; writes every row."""
    from lunanet.detect import trinary_tune

    preflight({"--json": json_path})
    payload = trinary_tune.tune(frames, trinary_tune.TUNE_SEED if seed is None else seed,
                                progress=not quiet)
    write_json(json_path, payload)
    best, dflt = payload["best"], payload["defaults"]
    print_table([
        ("configurations", payload["n_configurations"]),
        ("best F1", best["f1"]), ("best precision", best["precision"]),
        ("best recall", best["recall"]), ("defaults F1", dflt["f1"]),
        ("seconds", payload["seconds"]),
    ] + [(f"best {k}", v) for k, v in best["params"].items()], quiet)


_CATALOG_GLOBS = ("*.csv", "*.csv.gz")


def _catalog_files(data_dir: Path | None) -> tuple[Path, ...]:
    """The catalog files a command reads from ``--data-dir`` (inputs no output may replace)."""
    from lunanet.outputs import inputs_in

    return tuple(inputs_in(data_dir, *_CATALOG_GLOBS))


def _dem_files(dem_dir: Path | None) -> tuple[Path, ...]:
    """The DEM GeoTIFFs a command reads from ``--dem-dir``."""
    from lunanet.outputs import inputs_in

    return tuple(inputs_in(dem_dir, "*.tif", "*.tiff"))


def _csv(text: str | None, cast: type, option: str) -> tuple | None:
    """``"a,b"`` -> ``(cast(a), cast(b))``; ``None`` stays ``None``."""
    if text is None:
        return None
    try:
        return tuple(cast(p.strip()) for p in text.split(",") if p.strip())
    except ValueError:
        raise LunaNetError(f"{option} takes a comma-separated list of {cast.__name__} values; "
                           f"got {text!r}") from None


def _world_kind(world: str, *, wac: bool = False) -> str:
    """The ``--world`` value, checked: ``real`` or ``synthetic``, and ``wac`` where the
    command takes it (``wac=True``: navigate, montecarlo, evaluate-matcher, render)."""
    from lunanet.world import WORLD_KINDS

    kind = world.strip().lower()
    accepted = [k for k in WORLD_KINDS if wac or k != "wac"]
    if kind == "wac" and not wac:
        raise LunaNetError("--world wac (real WAC pixels over the WAC test strip) is for "
                           "evaluation: navigate, montecarlo, evaluate-matcher and render take "
                           f"it, this command does not; accepted here: {', '.join(accepted)}")
    if kind not in accepted:
        raise LunaNetError(f"--world takes one of {', '.join(accepted)}; got {world!r}")
    return kind


def _track_region(value: str | None) -> str | None:
    """The ``--track-region`` value, checked (``None``: not given)."""
    from lunanet.world import WAC_TRACK_REGIONS

    if value is None:
        return None
    region = value.strip().lower()
    if region not in WAC_TRACK_REGIONS:
        raise ConfigError(f"--track-region must be one of {', '.join(WAC_TRACK_REGIONS)} (the "
                          f"WAC test strip, validation or training region); got {value!r}")
    return region


def _check_wac_dir(wac_dir: Path | None, kind: str) -> None:
    """``--wac-dir`` only with the wac world (a mistyped ``--world`` would ignore it)."""
    if wac_dir is not None and kind != "wac":
        raise ConfigError(f"--wac-dir is the wac world's mosaic folder; this run's world is "
                          f"{kind!r} (add --world wac, or leave --wac-dir out)")


def _world_rows(info: dict[str, Any]) -> list[tuple[str, Any]]:
    """Table rows naming the world and, for the real one, its DEM."""
    rows: list[tuple[str, Any]] = [("world", info["world"])]
    if "map" in info:
        m = info["map"]
        by = ", ".join(f"{k} {v}" for k, v in (m.get("craters_by_source") or {}).items())
        rows.append(("map", f"{m.get('source')} ({by})" if by else m.get("source")))
    if "terrain" in info:
        t = info["terrain"]
        rows.append(("terrain", f"{t['source']}: {', '.join(t['files'])}"))
    if "imagery" in info:
        t = info["imagery"]
        rows.append(("imagery", f"WAC mosaic, {t['source']}: {t['dir']}"))
    return rows


_SCHEDULER_RE = re.compile(r"^(?:(?:tcp|tls)://)?(?P<host>[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?"
                           r"|\[[0-9A-Fa-f:.]+\]):(?P<port>[0-9]{1,5})$")


def _scheduler_address(scheduler: str | None) -> str | None:
    """The ``--scheduler`` value, checked: ``tcp://host:port``, ``tls://host:port`` or
    ``host:port`` (port 1-65535); anything else fails at once instead of after dask's
    connection timeout."""
    if scheduler is None:
        return None
    m = _SCHEDULER_RE.match(scheduler.strip())
    if m is None or not 1 <= int(m["port"]) <= 65535:
        raise ConfigError(f"--scheduler takes a dask scheduler address tcp://host:port or "
                          f"host:port (port 1-65535); got {scheduler!r}")
    from lunanet.sim.montecarlo import probe_scheduler

    probe_scheduler(scheduler.strip(), label="--scheduler")  # before any work, 10 s at most
    return scheduler.strip()


def _worker_count(workers: int | None) -> int:
    """The ``--workers`` value, checked: >= 1; not given: one per core
    (:func:`lunanet.sim.montecarlo.default_workers`). 0 is refused, not read as the default."""
    from lunanet.sim.montecarlo import default_workers

    if workers is None:
        return default_workers()
    if workers < 1:
        raise ConfigError(f"--workers takes a number of processes >= 1 (leave it out for one "
                          f"per core); got {workers}")
    return workers


#: The scenario fields ``montecarlo`` sets from its options, and those options.
_MONTECARLO_OPTIONS = {
    "trajectories": "--trajectories", "frames": "--frames", "detectors": "--detectors",
    "brightness": "--brightness", "seed": "--seed", "init": "--init",
    "other_brightness_trajectories": "--other-brightness-trajectories",
}


def _load_scenario(config: Path | None, options: dict[str, str], **overrides: Any) -> Any:
    """:func:`lunanet.sim.scenario.load_config` with the values of command-line options
    (``options``: scenario field -> option) checked first (:func:`_check_scenario_options`)."""
    from lunanet.sim.scenario import load_config

    _check_scenario_options({f: (o, overrides[f]) for f, o in options.items()
                             if overrides.get(f) is not None})
    return load_config(config, **overrides)


def _check_scenario_options(given: dict[str, tuple[str, Any]]) -> None:
    """Check scenario values that come from options (field -> (option, value)) against the
    fields' rules, so that a bad one is reported by its option and what the option accepts
    (``--frames must be a whole number from 2 to 100000; got -5``), not as a config field.

    Raises :class:`ConfigError` (one line, exit 2) naming every bad option."""
    from pydantic import ValidationError

    from lunanet.sim.scenario import ScenarioConfig

    try:
        ScenarioConfig.model_validate({f: v for f, (_, v) in given.items()})
    except ValidationError as exc:
        problems = [_option_problem(given[err["loc"][0]][0], str(err["loc"][0]), err)
                    for err in exc.errors() if err["loc"] and err["loc"][0] in given]
        if problems:
            raise ConfigError("; ".join(dict.fromkeys(problems))) from None


def _shown(value: Any) -> str:
    """An option's value as typed: numbers bare, text quoted, lists comma-separated."""
    if isinstance(value, (tuple, list)):
        return repr(",".join(str(v) for v in value)) if len(value) != 1 else _shown(value[0])
    return repr(value) if isinstance(value, str) else str(value)


def _option_problem(option: str, field: str, err: dict[str, Any]) -> str:
    """One pydantic error of scenario field ``field`` said of its option."""
    import typing

    from lunanet.sim.scenario import ScenarioConfig

    info = ScenarioConfig.model_fields[field]
    got = _shown(err["input"])
    kind = err["type"]
    if kind == "literal_error":
        choices = typing.get_args(info.annotation)
        return f"{option} takes one of {', '.join(map(str, choices))}; got {got}"
    if kind == "value_error":
        msg = err["msg"].removeprefix("Value error, ")
        return f"{option}: {msg}" if "got" in msg else f"{option}: {msg}; got {got}"
    bounds = {k: getattr(m, k) for m in info.metadata for k in ("ge", "gt", "le", "lt")
              if getattr(m, k, None) is not None}
    if bounds or kind.startswith(("int_", "float_", "finite")):
        number = "a whole number" if int in (info.annotation, *typing.get_args(
            info.annotation)) else "a finite number"
        if "ge" in bounds and "le" in bounds:
            rule = f" from {bounds['ge']} to {bounds['le']}"
        else:
            rule = "".join(f" {sign} {bounds[k]}" for k, sign in (
                ("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")) if k in bounds)
        return f"{option} must be {number}{rule}; got {got}"
    return f"{option}: {err['msg']}; got {got}"


def _montecarlo_and_report(cfg: Any, out: Path, workers: int, scheduler: str | None,
                           json_path: Path | None, quiet: bool) -> None:
    from lunanet.report import write_report
    from lunanet.sim.montecarlo import run_montecarlo
    from lunanet.sim.trial import trial_world_info

    world = trial_world_info(cfg)  # finds the DEM (or says where it looked) before any trial
    try:
        run = run_montecarlo(cfg, out, workers=workers, scheduler=scheduler,
                             progress=not quiet)
    except KeyboardInterrupt as exc:  # it says what is saved: past typer's bare exit 130
        raise _Interrupted(exc) from None
    report = write_report(out, config=cfg, trials=run.trials, world=world)
    payload = {**report.summary, "out_dir": str(out), "report": str(report.html_path),
               "trials_run": run.ran, "trials_resumed": run.resumed,
               "trials_rerun_damaged": len(run.rerun), "wall_s": run.wall_s, **world}
    write_json(json_path, payload)
    if not quiet:
        typer.echo(report.tables[-1].to_text())
        typer.echo(f"\n{run.ran} trials run, {run.resumed} resumed, in {run.wall_s:.1f} s")
        for k, v in _world_rows(world):
            typer.echo(f"{k}: {v}")
        typer.echo(f"report:  {report.html_path}")
        typer.echo(f"summary: {report.summary_path}")


@app.command("montecarlo")
def montecarlo_cmd(
    out: Path = typer.Option(..., "--out", help="Run folder (results, report); running again "
                             "with the same config resumes; a folder holding anything else "
                             "is refused."),
    config: Path | None = typer.Option(None, "--config", help="Scenario TOML (else defaults); "
                                       "the options below override it."),
    trajectories: int | None = typer.Option(None, "--trajectories", help="Trajectories (seeds)."),
    frames: int | None = typer.Option(None, "--frames", help="Frames per trajectory."),
    detectors: str | None = typer.Option(None, "--detectors", help="Comma-separated, e.g. "
                                         "lunanet,trinary."),
    brightness: str | None = typer.Option(None, "--brightness", help="Comma-separated levels, "
                                          "e.g. 0.7,1.0,1.3."),
    seed: int | None = typer.Option(None, "--seed", min=0, help="First trajectory seed."),
    init: str | None = typer.Option(None, "--init", help="Filter start: truth, perturbed or "
                                    "lost."),
    other_brightness_trajectories: int | None = typer.Option(
        None, "--other-brightness-trajectories",
        help="Fly levels other than 1.0 only on the first N trajectories (paper: 20)."),
    workers: int | None = typer.Option(None, "--workers", help="Local worker processes, "
                                       ">= 1 (default: one per core; 1: in this process)."),
    scheduler: str | None = typer.Option(None, "--scheduler", help="dask.distributed scheduler "
                                         "address (tcp://host:port or host:port): run the "
                                         "trials there."),
    world: str | None = typer.Option(None, "--world", help="real (GLD100 terrain, ground "
                                     "tracks kept on the DEM), synthetic, or wac (real WAC "
                                     "pixels, tracks over the WAC test strip, 350 km); "
                                     "default: the config's world, else real."),
    dem_dir: Path | None = DemDirOpt,
    wac_dir: Path | None = WacDirOpt,
    track_region: str | None = TrackRegionOpt,
    map_name: str | None = ConfigMapOpt,
    trajectory: str | None = TrajectoryOpt,
    attitude_noise_deg: float | None = AttNoiseOpt,
    attitude_bias_deg: float | None = AttBiasOpt,
    star_tracker: bool | None = StarTrackerOpt,
    off_nadir_deg: float | None = OffNadirOpt,
    off_nadir_azimuth_deg: float | None = OffNadirAzOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """The paper's experiment: every detector x brightness on the same trajectories."""
    workers = _worker_count(workers)
    scheduler = _scheduler_address(scheduler)
    preflight({"--json": json_path}, dirs={"--out": out}, inputs=(config, *_dem_files(dem_dir)))

    cfg = _load_scenario(config, _MONTECARLO_OPTIONS, trajectories=trajectories,
                         frames=frames, detectors=_csv(detectors, str, "--detectors"),
                         brightness=_csv(brightness, float, "--brightness"), seed=seed,
                         init=init, other_brightness_trajectories=other_brightness_trajectories,
                         world=None if world is None else _world_kind(world, wac=True),
                         dem_dir=dem_dir, wac_dir=wac_dir, map=map_name, trajectory=trajectory,
                         attitude_noise_deg=attitude_noise_deg,
                         attitude_bias_deg=attitude_bias_deg, star_tracker=star_tracker,
                         track_region=_track_region(track_region),
                         off_nadir_deg=off_nadir_deg,
                         off_nadir_azimuth_deg=off_nadir_azimuth_deg)
    _check_wac_dir(wac_dir, cfg.world.kind)
    _montecarlo_and_report(cfg, out, workers, scheduler, json_path, quiet)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("lunanet-demo"), "--out", help="Run folder of the demo."),
    workers: int | None = typer.Option(None, "--workers", help="Local worker processes, >= 1 "
                                       "(default: one per core)."),
    world: str = typer.Option("real", "--world", help="real (default: GLD100 terrain; with no "
                              "DEM set up, the region shipped in the package) or synthetic."),
    dem_dir: Path | None = DemDirOpt,
    map_name: str = typer.Option("auto", "--map", help="Crater map: auto (default: the dense "
                                 "LU1319381 where it covers, Head 2010 + Povilaitis 2018 "
                                 "elsewhere), lu1319381 or head-povilaitis."),
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """A small version of the experiment (3 trajectories x 40 frames), with its report."""
    from lunanet.sim.montecarlo import demo_config
    from lunanet.sim.trial import trial_world_info

    workers = _worker_count(workers)
    preflight({"--json": json_path}, dirs={"--out": out}, inputs=_dem_files(dem_dir))
    cfg = demo_config(world=_world_kind(world), dem_dir=dem_dir, map=map_name)
    if not quiet:
        n = cfg.trajectories * len(cfg.detectors) * len(cfg.brightness)
        where = ", ".join(f"{k} {v}" for k, v in _world_rows(trial_world_info(cfg)))
        typer.echo(f"LunaNet demo: {cfg.trajectories} trajectories x {cfg.frames} frames, "
                   f"detectors {', '.join(cfg.detectors)}, brightness "
                   f"{', '.join(f'{b:g}' for b in cfg.brightness)} ({n} trials), {where} "
                   f"-> {out}")
    _montecarlo_and_report(cfg, out, workers, None, json_path, quiet)


@app.command("evaluate-matcher")
def evaluate_matcher_cmd(
    detector: str = typer.Option(..., "--detector", help="truth, lunanet or trinary."),
    frames: int = typer.Option(40, "--frames", help="Fresh frames to simulate and match."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the poses, suns, pose errors, "
                             "noise."),
    pose_error_m: float = typer.Option(500.0, "--pose-error-m", help="Estimated-position "
                                       "error, m (random direction; also the stated sigma)."),
    brightness: float = typer.Option(1.0, "--brightness", help="Scene brightness factor."),
    source: str = typer.Option("auto", "--source", help="auto, render or synthetic (truth "
                               "detector only: no image)."),
    region: str = typer.Option("held_out", "--region", help="held_out, train or any."),
    detection_sigma_px: float | None = typer.Option(None, "--detection-sigma-px", help="The "
                                                    "matcher's detection centre sigma, px."),
    calibrate_frames: int = typer.Option(0, "--calibrate-frames", help="First measure the "
                                         "detector's noise model on this many training-region "
                                         "frames (0: defaults)."),
    truth_noise_px: float = TruthNoiseOpt,
    truth_false_fraction: float = TruthFalseOpt,
    truth_drop_fraction: float = typer.Option(0.0, "--truth-drop-fraction", help="truth "
                                              "detector: share of true rims dropped."),
    world: str = WacWorldOpt,
    dem_dir: Path | None = DemDirOpt,
    wac_dir: Path | None = WacDirOpt,
    map_name: str = MapOpt,
    data_dir: Path | None = DataDirOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Crater identification quality (correct and false match rates) on simulated frames."""
    from lunanet.match import MatchConfig
    from lunanet.sim.evaluate_matcher import evaluate_matcher
    from lunanet.world import make_world

    preflight({"--json": json_path}, inputs=_dem_files(dem_dir))
    kind = _world_kind(world, wac=True)
    _check_wac_dir(wac_dir, kind)

    config = None if detection_sigma_px is None else MatchConfig(
        detection_sigma_px=detection_sigma_px)
    payload = evaluate_matcher(
        detector=detector, frames=frames, seed=seed, pose_error_m=pose_error_m,
        brightness=brightness, source=source, region=region, config=config,
        calibrate_frames=calibrate_frames, truth_noise_px=truth_noise_px,
        truth_false_fraction=truth_false_fraction, truth_drop_fraction=truth_drop_fraction,
        progress=not quiet, world=make_world(kind, dem_dir=dem_dir, map_name=map_name,
                                             data_dir=data_dir, wac_dir=wac_dir),
    )
    write_json(json_path, payload)
    print_table([(k, "-" if payload[k] is None else payload[k]) for k in (
        "detector", "frame_source", "pose_error_m", "correct_match_rate", "false_match_rate",
        "wrong_identity_rate", "matches_per_frame", "n_true_matches", "n_accepted", "n_correct",
        "n_false", "match_ms_median",
    )] + _world_rows(payload), quiet)


@app.command("identify")
def identify_cmd(
    image: Path = typer.Argument(..., help="8-bit or 16-bit grayscale image of a nadir frame."),
    alt_km: float = typer.Option(..., "--alt-km", help="Approximate camera altitude above the "
                                 "1737.4 km sphere, km."),
    detector: str = typer.Option("lunanet", "--detector", help="lunanet or trinary."),
    fov_deg: float = typer.Option(70.0, "--fov-deg", help="Horizontal field of view, deg."),
    attitude: str | None = typer.Option(None, "--attitude", help="MCMF -> camera rotation: 9 "
                                        "comma-separated numbers, row by row (default: "
                                        "unknown rotation about a nadir boresight)."),
    weights: Path | None = typer.Option(None, "--weights", help="LunaNet weights file "
                                        "(default: the shipped ones)."),
    data_dir: Path | None = DataDirOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Lost-in-space identification of one image: its catalog craters and the camera pose."""
    from lunanet.identify.image import identify_image

    inputs = (image, weights, *_catalog_files(data_dir))
    preflight({"--json": json_path}, inputs=inputs)
    rot = None
    if attitude is not None:
        vals = _csv(attitude, float, "--attitude")
        if vals is None or len(vals) != 9:
            raise ConfigError(f"--attitude takes 9 comma-separated numbers (a 3x3 rotation, row "
                              f"by row); got {attitude!r}")
        rot = [list(vals[0:3]), list(vals[3:6]), list(vals[6:9])]
    payload = identify_image(image, alt_km=alt_km, detector=detector, fov_deg=fov_deg,
                             attitude=rot, weights=weights, data_dir=data_dir)
    write_json(json_path, payload, inputs=inputs)
    rows: list[tuple[str, Any]] = [
        ("image", payload["image"]), ("detections", payload["n_detections"]),
        ("refused", payload["refused"]), ("reason", payload["reason"] or "-"),
        ("identified", len(payload["identified"])), ("confidence", payload["confidence"]),
    ]
    if payload["position_m"] is not None:
        rows += [("lat deg", payload["lat_deg"]), ("lon deg", payload["lon_deg"]),
                 ("alt km", payload["alt_km"]),
                 ("position sigma m", ", ".join(f"{v:.0f}" for v in payload["position_sigma_m"]))]
    rows += [("identify ms", payload["elapsed_ms"]), ("detect ms", payload["detect_ms"])]
    print_table(rows, quiet)


@app.command("evaluate-identification")
def evaluate_identification_cmd(
    frames: int = typer.Option(100, "--frames", help="Fresh frames to simulate and identify."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the poses, suns, altitude "
                             "errors, noise."),
    detector: str = typer.Option("lunanet", "--detector", help="lunanet, trinary or truth."),
    attitude: str = typer.Option("known", "--attitude", help="known (star tracker) or unknown "
                                 "(nadir camera, rotation about the boresight unknown)."),
    alt_km_min: float = typer.Option(100.0, "--alt-km-min", help="Lowest altitude, km."),
    alt_km_max: float = typer.Option(100.0, "--alt-km-max", help="Highest altitude, km."),
    altitude_sigma_m: float = typer.Option(1000.0, "--altitude-sigma-m", help="Error of the "
                                           "altitude given to the identifier, m (1 sigma)."),
    brightness: float = typer.Option(1.0, "--brightness", help="Scene brightness factor."),
    source: str = typer.Option("auto", "--source", help="auto, render or synthetic (truth "
                               "detector only: no image)."),
    region: str = typer.Option("held_out", "--region", help="held_out, train or any."),
    truth_noise_px: float = TruthNoiseOpt,
    truth_false_fraction: float = TruthFalseOpt,
    world: str = WorldOpt,
    dem_dir: Path | None = DemDirOpt,
    map_name: str = MapOpt,
    data_dir: Path | None = DataDirOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Lost-in-space identification quality (correct, false, refused; pose error; time) on
    simulated frames, with no position prior."""
    from lunanet.sim.evaluate_identification import evaluate_identification
    from lunanet.world import make_world

    preflight({"--json": json_path}, inputs=_dem_files(dem_dir))
    kind = attitude.strip().lower()
    if kind not in ("known", "unknown"):
        raise ConfigError(f"--attitude takes known or unknown; got {attitude!r}")
    payload = evaluate_identification(
        detector=detector, frames=frames, seed=seed,
        world=make_world(_world_kind(world), dem_dir=dem_dir, map_name=map_name,
                         data_dir=data_dir),
        brightness=brightness, source=source, region=region,
        alt_km_range=(alt_km_min, alt_km_max), attitude_known=kind == "known",
        altitude_sigma_m=altitude_sigma_m, truth_noise_px=truth_noise_px,
        truth_false_fraction=truth_false_fraction, progress=not quiet,
    )
    write_json(json_path, payload)
    print_table([(k, "-" if payload[k] is None else payload[k]) for k in (
        "detector", "frame_source", "attitude_known", "frames", "frames_eligible",
        "correct_identification_rate", "false_identification_rate", "refusal_rate",
        "n_wrong_all", "position_error_m_median", "position_error_m_p95", "median_ms", "p90_ms",
        "cpu_ms_median", "index_source", "index_build_s",
    )] + _world_rows(payload), quiet)


@app.command("navigate")
def navigate_cmd(
    detector: str = typer.Option("lunanet", "--detector", help="lunanet, trinary or truth."),
    seed: int = typer.Option(1, "--seed", min=0, help="Trajectory seed."),
    frames: int | None = typer.Option(None, "--frames", help="Camera frames (dt apart; "
                                      "default 120, a descent 240)."),
    init: str = typer.Option("truth", "--init", help="Filter start: truth, perturbed or lost "
                             "(no state: lost-in-space identification, then the EKF)."),
    brightness: float = typer.Option(1.0, "--brightness", help="Image brightness scale."),
    config: Path | None = typer.Option(None, "--config", help="Scenario TOML."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the error plot to this PNG."),
    world: str | None = typer.Option(None, "--world", help="real (GLD100 terrain, the ground "
                                     "track kept on the DEM), synthetic, or wac (real WAC "
                                     "pixels, the track over the WAC test strip, 350 km); "
                                     "default: the config's world, else real."),
    dem_dir: Path | None = DemDirOpt,
    wac_dir: Path | None = WacDirOpt,
    track_region: str | None = TrackRegionOpt,
    map_name: str | None = ConfigMapOpt,
    trajectory: str | None = TrajectoryOpt,
    attitude_noise_deg: float | None = AttNoiseOpt,
    attitude_bias_deg: float | None = AttBiasOpt,
    star_tracker: bool | None = StarTrackerOpt,
    off_nadir_deg: float | None = OffNadirOpt,
    off_nadir_azimuth_deg: float | None = OffNadirAzOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Fly one trajectory closed-loop: render, detect, match, EKF; errors against truth."""
    from lunanet.outputs import PLOT_SUFFIXES
    from lunanet.sim.trial import run_trial, trial_world_info

    inputs = (config, *_dem_files(dem_dir))
    # before the flight: a trajectory is not flown to find its results cannot be written
    preflight({"--json": json_path, "--plot": plot}, inputs=inputs,
              suffixes={"--plot": PLOT_SUFFIXES})

    options = {"frames": "--frames", "init": "--init", "detectors": "--detector",
               "brightness": "--brightness"}
    given = dict(init=init, detectors=(detector,), brightness=(brightness,),
                 world=None if world is None else _world_kind(world, wac=True),
                 dem_dir=dem_dir, wac_dir=wac_dir, map=map_name, trajectory=trajectory,
                 attitude_noise_deg=attitude_noise_deg, attitude_bias_deg=attitude_bias_deg,
                 star_tracker=star_tracker, track_region=_track_region(track_region),
                 off_nadir_deg=off_nadir_deg, off_nadir_azimuth_deg=off_nadir_azimuth_deg)
    cfg = _load_scenario(config, options, frames=frames, **given)
    if frames is None and cfg.trajectory.kind != "descent":
        # an orbit's --frames default (it has always overridden the config's frames)
        cfg = _load_scenario(config, options, frames=120, **given)
    _check_wac_dir(wac_dir, cfg.world.kind)
    info = trial_world_info(cfg)
    result = run_trial(cfg, detector, brightness, seed, progress=not quiet)
    if plot is not None:
        from lunanet.report.plots import plot_trial

        plot_trial(result, plot)
    summary = {k: (None if isinstance(v, float) and v != v else v)  # NaN: never acquired
               for k, v in result.summary().items()}
    if "nav_events" in result.meta:  # a lost start, faults or recovery on
        events = result.meta["nav_events"]
        summary["acquired_frame"] = result.meta.get("acquired_frame")
        summary["divergences"] = sum(e["kind"] == "divergence" for e in events)
        summary["resets"] = sum(e["kind"] == "reset" for e in events)
    payload = {**summary, **info,
               "noise": cfg.filter.noise_figures(detector, cfg.world.kind, cfg.match).to_dict()}
    if "trajectory" in result.meta:
        figures = _descent_figures(result)
        summary.update(figures)
        payload.update(figures)
    for key in ("trajectory", "attitude", "camera"):  # a descent; a star tracker's assumed/true
        # errors; an oblique camera's tilt
        if key in result.meta:
            payload[key] = result.meta[key]
    if "nav_events" in result.meta:
        payload["nav_events"] = result.meta["nav_events"]
        payload["faults"] = result.meta.get("faults")
    write_json(json_path, payload, inputs=inputs)
    print_table([(k, "-" if v is None else v) for k, v in summary.items()] + _world_rows(info),
                quiet)


def _descent_figures(result: Any) -> dict[str, Any]:
    """The figures of a descent at its last frame (the periapsis): altitude, the filter's
    3-sigma (``3 sqrt(trace P_pos)``), craters per frame over the first and last quarters, and
    the mean position error and RMS / PCRB over the last quarter; NaN figures (no estimate)
    are None."""
    import numpy as np

    err = result.position_error_norm_m
    sig3 = 3.0 * np.sqrt(np.sum(result.position_sigma_m ** 2, axis=1))
    q = slice(3 * len(err) // 4, None)
    with np.errstate(invalid="ignore"):
        ratio = float(np.sqrt(np.mean(err[q] ** 2)) / np.sqrt(np.mean(
            result.bound_position_rms_m[q] ** 2)))
    n = len(err)
    out = {"final_altitude_km": result.meta["trajectory"]["last_alt_km"],
            "first_altitude_km": result.meta["trajectory"]["first_alt_km"],
            "first_quarter_craters_per_frame": float(np.mean(
                result.craters_matched[: max(n // 4, 1)])),
            "last_quarter_craters_per_frame": float(np.mean(result.craters_matched[q])),
            "final_position_3sigma_m": float(sig3[-1]),
            "last_quarter_position_error_m_mean": float(np.mean(err[q])),
            "last_quarter_rms_over_pcrb": ratio}
    # NaN (a lost start that never acquired has no estimate): null in the JSON
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in out.items()}


@app.command("render")
def render_cmd(
    lat: float = typer.Option(..., "--lat", help="Latitude of the sub-camera point, degrees."),
    lon: float = typer.Option(..., "--lon", help="East longitude, degrees."),
    alt_km: float = typer.Option(100.0, "--alt-km", help="Altitude above the sphere, km."),
    sun_el: float = typer.Option(30.0, "--sun-el", help="Sun elevation at the centre, (0, 90]."),
    sun_az: float = typer.Option(90.0, "--sun-az", help="Sun azimuth, degrees from north to east."),
    brightness: float = typer.Option(1.0, "--brightness", help="Radiance scale (0.7/1.0/1.3)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Sensor-noise seed."),
    out: Path = typer.Option(..., "--out", help="Frame PNG to write."),
    mask: Path | None = typer.Option(None, "--mask", help="Ring-mask PNG to write (0/255)."),
    sheet: Path | None = typer.Option(None, "--sheet", help="Side-by-side PNG: frame | mask | "
                                      "truth ellipses."),
    heading: float = typer.Option(90.0, "--heading", help="Image +x on the ground, degrees "
                                  "clockwise from north (90: east)."),
    mask_width: int = typer.Option(1, "--mask-width", help="Ring width, px."),
    mask_source: str = typer.Option("all", "--mask-source", help="all or catalog."),
    world: str = WacWorldOpt,
    dem_dir: Path | None = DemDirOpt,
    wac_dir: Path | None = WacDirOpt,
    map_name: str = MapOpt,
    data_dir: Path | None = DataDirOpt,
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """One simulated camera frame (nadir view) above a place, with its mask and truth."""
    from lunanet.camera import Camera
    from lunanet.coverage import require_covered, world_info
    from lunanet.render import pose_over
    from lunanet.render.io import check_render_request, render_to_files
    from lunanet.world import make_world

    png = (".png",)
    check_render_request(lat_deg=lat, lon_deg=lon, alt_km=alt_km, sun_el_deg=sun_el,
                         sun_az_deg=sun_az, brightness=brightness, heading_deg=heading,
                         mask_width_px=mask_width, option=_RENDER_OPTIONS)
    preflight({"--out": out, "--mask": mask, "--sheet": sheet, "--json": json_path},
              inputs=_dem_files(dem_dir), suffixes={"--out": png, "--mask": png, "--sheet": png})
    kind = _world_kind(world, wac=True)
    _check_wac_dir(wac_dir, kind)
    true_world = make_world(kind, dem_dir=dem_dir, map_name=map_name, data_dir=data_dir,
                            wac_dir=wac_dir)
    camera = Camera()
    require_covered(true_world, pose_over(lat, lon, alt_km, heading), camera)
    payload = render_to_files(
        lat_deg=lat, lon_deg=lon, alt_km=alt_km, sun_el_deg=sun_el, sun_az_deg=sun_az,
        brightness=brightness, seed=seed, out=out, mask=mask, sheet=sheet, heading_deg=heading,
        mask_width_px=mask_width, mask_source=mask_source, world=true_world, camera=camera,
    )
    if sheet is not None:
        _label_sheet(sheet, payload)
    payload.update(world_info(true_world))
    write_json(json_path, payload, inputs=_dem_files(dem_dir))
    print_table(
        [
            ("size", f"{payload['width']}x{payload['height']}"),
            ("catalog craters", payload["visible_catalog_craters"]),
            ("all craters", payload["visible_craters"]),
            ("render ms", payload["render_ms"]),
            *_world_rows(payload),
            ("written", ", ".join(payload["files"].values())),
        ],
        quiet,
    )


_RENDER_OPTIONS = {"lat_deg": "--lat", "lon_deg": "--lon", "alt_km": "--alt-km",
                   "sun_el_deg": "--sun-el", "sun_az_deg": "--sun-az",
                   "brightness": "--brightness", "heading_deg": "--heading",
                   "mask_width_px": "--mask-width"}
"""The names ``lunanet render``'s range checks give the numbers they check."""


def _label_sheet(sheet: Path, payload: dict[str, Any]) -> None:
    """Add the legend to the ``--sheet`` PNG that :func:`lunanet.render.io.render_to_files`
    wrote: the panels' names and the colours of the truth rims
    (:func:`lunanet.legend.label_frame_sheet`); rewritten atomically."""
    import cv2

    from lunanet.files import write_png
    from lunanet.legend import label_frame_sheet

    bgr = cv2.imread(str(sheet), cv2.IMREAD_COLOR)
    if bgr is None:  # pragma: no cover - the file was just written
        raise LunaNetError(f"cannot read back the --sheet file {sheet}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    n_catalog = int(payload["visible_catalog_craters"])
    label_frame_sheet(rgb, n_catalog=n_catalog,
                      n_background=int(payload["visible_craters"]) - n_catalog)
    write_png(sheet, rgb)


@app.command("bench")
def bench_cmd(
    quick: bool = typer.Option(False, "--quick", help="Few repeats, under a minute (rough)."),
    threads: str = typer.Option("1,2", "--threads", help="Comma-separated torch/OpenCV thread "
                                "counts for the detectors and the navigation step."),
    seed: int = typer.Option(0, "--seed", min=0, help="Trajectory seed of the benchmark frames."),
    weights: Path | None = typer.Option(None, "--weights", help="LunaNet weights to time "
                                        "(default: the shipped ones)."),
    world: str = typer.Option("synthetic", "--world", help="World of the timed frames: "
                              "synthetic (default: the published budgets) or real."),
    json_path: Path | None = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Per-stage speed (render, detect, match, EKF update, navigation step) against budgets."""
    from lunanet.bench import format_table, run_benchmarks

    preflight({"--json": json_path}, inputs=(weights,))

    payload = run_benchmarks(threads=_csv(threads, int, "--threads"), quick=quick, seed=seed,
                             weights=weights, progress=not quiet, world=_world_kind(world))
    write_json(json_path, payload, inputs=(weights,))
    if not quiet:
        typer.echo(format_table(payload))


class _Interrupted(Exception):
    """Carries an interruption that says what is saved (:class:`lunanet.interrupt.Interrupted`)
    or how to go on (``resume(args) -> str``) past typer, which turns a ``KeyboardInterrupt``
    into a bare exit 130."""

    def __init__(self, exc: KeyboardInterrupt, resume: Any = None) -> None:
        super().__init__(str(exc))
        self.exc = exc
        self.resume = resume


def _command(args: list[str]) -> str:
    import shlex

    return shlex.join(["lunanet", *args])


def _resume_hint(args: list[str]) -> str:
    return f"run the same command again to resume: {_command(args)}"


def _interrupted(exc: BaseException | None, args: list[str], resume: Any = None) -> int:
    """Print one line for an interruption; return 128 + the signal number."""
    from lunanet.interrupt import Interrupted, exit_status, received_signal, signal_name

    if isinstance(exc, Interrupted) and exc.progress is not None:
        typer.echo(exc.message(resume=_resume_hint(args)), err=True)
        return exc.exit_status
    signum = exc.signum if isinstance(exc, Interrupted) else \
        (received_signal() or 2)  # SIGINT: a KeyboardInterrupt not from a signal
    tail = f": {resume(args)}" if resume is not None else ""
    typer.echo(f"interrupted by {signal_name(signum)}{tail}", err=True)
    return exit_status(signum)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the app, turning expected errors into one line and exit 2.

    SIGINT, SIGTERM and SIGHUP stop a command cleanly (:func:`lunanet.interrupt.handle_signals`:
    worker pools shut down, locks released) with one line saying what is saved and how to
    resume, and exit 128 + the signal number (130, 143, 129)."""
    from lunanet.interrupt import handle_signals

    args = [str(a) for a in (sys.argv[1:] if argv is None else argv)]
    with handle_signals():
        return _main(args)


def _main(args: list[str]) -> int:
    from lunanet.interrupt import WorkerLostError

    try:
        code = app(args=args, standalone_mode=False)
        if code == 130:  # typer turns a KeyboardInterrupt (our signals too) into 130
            return _interrupted(None, args)
        if isinstance(code, int) and code:
            return code
    except _Interrupted as stop:
        return _interrupted(stop.exc, args, stop.resume)
    except WorkerLostError as exc:
        typer.echo(f"error: {exc.message(resume=_resume_hint(args))}", err=True)
        return 2
    except LunaNetError as exc:
        # One line, however long the underlying message (e.g. torch's state-dict report).
        msg = " ".join(str(exc).split())
        typer.echo(f"error: {msg[:2000]}", err=True)
        return 2
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        typer.echo("aborted", err=True)
        return 130
    except KeyboardInterrupt as exc:
        return _interrupted(exc, args)
    except Exception as exc:
        # Usage errors (unknown option, bad value) from typer's click layer carry show().
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):
            exc.show()
            return int(exc.exit_code)
        if os.environ.get("LUNANET_DEBUG"):
            raise
        msg = " ".join(str(exc).split())[:500]
        typer.echo(
            f"internal error: {type(exc).__name__}: {msg} (a bug: please report it; set "
            "LUNANET_DEBUG=1 for the traceback)",
            err=True,
        )
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
