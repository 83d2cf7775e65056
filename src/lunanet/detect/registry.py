"""The one detector registry: names, factories, and one way to run any detector on a frame.

* ``"lunanet"``: :class:`lunanet.detect.lunanet.LunaNetDetector`, the U-Net (reads the image;
  ignores the sun);
* ``"trinary"``: :class:`lunanet.detect.trinary.TrinaryEdgeDetector`, the baseline (reads the
  image and the sun azimuth in it);
* ``"truth"``: :class:`lunanet.detect.truth.TruthDetector`, the frame's true rims with a noise
  model (reads the truth, no image).

Every detector follows :class:`lunanet.detect.base.Detector`: a ``name``, ``uses_sun`` (whether
the sun azimuth in the image changes its result) and ``detect(image, *,
sun_azimuth_image_rad=None)``. A *truth reader* (``reads_truth = True``) instead makes its
detections from the frame's true rim ellipses (``detect_truth``). :func:`run_detector` runs
either kind the same way, so callers never test a detector's name or probe its signature.

To add a detector: write a class with ``name``, ``uses_sun`` and ``detect`` (see
``docs/ARCHITECTURE.md``), and add one line to :data:`_FACTORIES` below. The class is imported
on first use only (torch is imported only when ``"lunanet"`` is built).
"""

from __future__ import annotations

import hashlib
import importlib
import json
from typing import TYPE_CHECKING, Any

import numpy as np

from lunanet.errors import ConfigError
from lunanet.worldkind import WORLD_KINDS

if TYPE_CHECKING:  # pragma: no cover - annotations only: importing the registry stays light
    from lunanet.camera import Ellipse

__all__ = ["DETECTOR_NAMES", "MEASURED_NOISE_FILE", "detector_arithmetic",
           "detector_fingerprint", "detector_fingerprint_aliases", "detector_inputs_mtime",
           "get_detector", "measured_noise", "reads_truth",
           "run_detector", "uses_sun", "uses_view"]

# name -> (module, class): the factory of each detector, imported when first built.
_FACTORIES: dict[str, tuple[str, str]] = {
    "lunanet": ("lunanet.detect.lunanet", "LunaNetDetector"),
    "trinary": ("lunanet.detect.trinary", "TrinaryEdgeDetector"),
    "truth": ("lunanet.detect.truth", "TruthDetector"),
}

DETECTOR_NAMES: tuple[str, ...] = tuple(_FACTORIES)
"""Names accepted by :func:`get_detector` (and by ``--detector`` / scenario ``detectors``)."""


def get_detector(name: str, **kwargs: Any) -> Any:
    """A detector by name, built with ``kwargs``.

    Parameters
    ----------
    name : {"lunanet", "trinary", "truth"}
        Case and surrounding spaces are ignored.
    **kwargs
        Options of the detector's class: ``"lunanet"``: :class:`LunaNetDetector` (e.g.
        ``weights=``, ``threshold=``, ``threads=``, ``scales=`` for image-pyramid inference);
        ``"trinary"``: ``TrinaryEdgeDetector`` (e.g. ``params="wac"``); ``"truth"``:
        ``TruthDetector`` (``noise_px=``, ``false_fraction=``, ``drop_fraction=``, ``seed=``,
        ...).

    Raises
    ------
    ConfigError
        For any other name (the message lists the accepted ones).
    """
    key = str(name).strip().lower()
    if key not in _FACTORIES:
        raise ConfigError(f"unknown detector {name!r}; accepted: {', '.join(DETECTOR_NAMES)}")
    module, cls = _FACTORIES[key]
    return getattr(importlib.import_module(module), cls)(**kwargs)


MEASURED_NOISE_FILE = "measured_noise.json"
"""The measured measurement models of the shipped detectors, beside their weights
(``lunanet/detect/weights/measured_noise.json``; written by ``python -m
benchmarks.bench_noise_model --package-data ...``, each entry with its provenance)."""

FILTER_TUNING_FILE = "filter_tuning.json"
"""The navigation filter's tuning of each shipped detector, beside its measured noise
(``lunanet/detect/weights/filter_tuning.json``; written by ``python -m benchmarks.tune_filter
--package-data ...`` from closed-loop replays on training-region trajectories)."""

_NOISE_CACHE: dict[str, Any] = {}


def _package_table(filename: str, what: str) -> dict[str, Any]:
    if filename not in _NOISE_CACHE:
        from importlib.resources import files

        path = files("lunanet.detect").joinpath("weights", filename)
        try:
            table = json.loads(path.read_text())
        except FileNotFoundError:
            table = {"detectors": {}}
        except (OSError, ValueError) as exc:
            raise ConfigError(f"the package's {what} file {path} cannot be read: "
                              f"{exc}; reinstall lunanet") from None
        _NOISE_CACHE[filename] = table
    return _NOISE_CACHE[filename]


def _noise_table() -> dict[str, Any]:
    return _package_table(MEASURED_NOISE_FILE, "measured noise")


def _check_pair(name: str, world: str) -> str:
    key = str(name).strip().lower()
    if key not in _FACTORIES:
        raise ConfigError(f"unknown detector {name!r}; accepted: {', '.join(DETECTOR_NAMES)}")
    if world not in WORLD_KINDS:
        raise ConfigError(f"unknown world {world!r}; accepted: {', '.join(WORLD_KINDS)}")
    return key


def filter_tuning(name: str, world: str) -> dict[str, Any] | None:
    """The filter tuning of detector ``name`` in ``world``, or None (untuned: factors 1).

    An entry of :data:`FILTER_TUNING_FILE`: ``pixel_sigma_factor`` and
    ``catalog_error_factor``, the factors the navigator applies to the detector's measured
    centre noise and landmark error in its filter and matcher (the bound keeps the measured
    figures; :class:`lunanet.sim.scenario.FilterConfig`), chosen by closed-loop replays of
    training-region trajectories, with ``provenance`` (command, trajectories, the grid). The
    truth detector has none (its noise is exactly what it injects). A copy.

    Raises
    ------
    ConfigError
        Unknown detector name or world.
    """
    key = _check_pair(name, world)
    entry = _package_table(FILTER_TUNING_FILE, "filter tuning").get("detectors", {}).get(
        key, {}).get(world)
    return None if entry is None else json.loads(json.dumps(entry))


def measured_noise(name: str, world: str) -> dict[str, Any] | None:
    """The measured measurement model of detector ``name`` in ``world``, or None.

    For ``"lunanet"`` and ``"trinary"``: the entry of :data:`MEASURED_NOISE_FILE` (shipped
    with the weights), measured on training-region frames of that world with the shipped
    weights and parameters: ``pixel_sigma_px`` (per-frame centre noise per image axis, px),
    ``landmark`` (per catalog source ``{s0_m, k_radius}``: the per-crater static offset of
    the detected centre, m: the detector's own view of the rim in the synthetic world, plus
    the catalog's real error in the real world), ``diameter_sigma_frac`` (detected over
    catalog radius: root sum square of bias and spread), ``radius_bias_frac``,
    ``sun_bias_over_r`` (mean centre offset towards the sun, fraction of the radius),
    ``tails`` and ``provenance``. For ``"truth"``: its own noise model (``noise_px``, no
    static offset, no bias), ``provenance.source = "TruthDetector defaults"``.
    A copy; None when nothing was measured for that pair.

    Raises
    ------
    ConfigError
        Unknown detector name or world.
    """
    key = _check_pair(name, world)
    if key == "truth":
        from lunanet.detect.truth import TruthDetector

        t = TruthDetector()
        return {"pixel_sigma_px": t.noise_px, "landmark": None, "diameter_sigma_frac": None,
                "radius_bias_frac": 0.0, "sun_bias_over_r": 0.0,
                "provenance": {"source": "TruthDetector defaults (its injected noise)"}}
    entry = _noise_table().get("detectors", {}).get(key, {}).get(world)
    return None if entry is None else json.loads(json.dumps(entry))


def _plain(value: Any) -> Any:
    """JSON data of a detector attribute (pydantic models, dataclasses, numpy, tuples)."""
    if hasattr(value, "model_dump"):
        return _plain(value.model_dump(mode="json"))
    if hasattr(value, "__dataclass_fields__"):
        from dataclasses import asdict

        return _plain(asdict(value))
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic | np.ndarray):
        return _plain(value.tolist())
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def detector_fingerprint(detector: Any) -> str:
    """SHA-256 (hex) of everything a detector's output depends on.

    The detector's own ``fingerprint()`` when it has one (LunaNet: the weights file's SHA-256
    and its post-processing settings); otherwise its class and its public attributes
    (trinary: its parameter set and seed; truth: its noise model and seed). Two detectors with
    the same fingerprint and the same :func:`detector_arithmetic` give the same detections.
    """
    own = getattr(detector, "fingerprint", None)
    if callable(own):
        return str(own())
    attrs = {k: _plain(v) for k, v in sorted(vars(detector).items()) if not k.startswith("_")}
    payload = {"detector": str(getattr(detector, "name", type(detector).__name__)),
               "class": f"{type(detector).__module__}.{type(detector).__qualname__}",
               "attrs": attrs}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def detector_arithmetic(detector: Any) -> str | None:
    """The arithmetic a detector computes in (LunaNet: ``"float32"`` or ``"bfloat16"``), or
    None for one whose output does not depend on it (trinary, truth)."""
    own = getattr(detector, "arithmetic", None)
    return None if own is None else str(own)


def detector_fingerprint_aliases(detector: Any) -> tuple[str, ...]:
    """Older fingerprints of the same detector model (LunaNet: those that named the
    arithmetic), accepted when a run folder written with them is resumed."""
    own = getattr(detector, "legacy_fingerprints", None)
    return tuple(str(f) for f in own()) if callable(own) else ()


def detector_inputs_mtime(detector: Any) -> float | None:
    """When the files a detector loads last changed (POSIX s), or None for a detector that
    loads none (its settings are in the code)."""
    own = getattr(detector, "inputs_mtime", None)
    return float(own()) if callable(own) else None


def uses_sun(detector: Any) -> bool:
    """Whether a detector's result depends on the sun azimuth it is given (``uses_sun``;
    False for objects that do not say, which are then never given it)."""
    return bool(getattr(detector, "uses_sun", False))


def uses_view(detector: Any) -> bool:
    """Whether a detector takes the frame's known pose (``uses_view``: a
    :class:`lunanet.camera.SurfaceView` for its foreshortening-aware ellipse limit)."""
    return bool(getattr(detector, "uses_view", False))


def reads_truth(detector: Any) -> bool:
    """Whether a detector makes its detections from the frame's true rims (``reads_truth``)."""
    return bool(getattr(detector, "reads_truth", False))


def run_detector(
    detector: Any,
    image: np.ndarray | None,
    *,
    sun_azimuth_image_rad: float | None = None,
    truth_ellipses: Any = None,
    image_shape: tuple[int, int] | None = None,
    seed: int = 0,
    view: Any = None,
) -> tuple[list[Ellipse], np.ndarray | None]:
    """One frame's detections, whatever the detector.

    Parameters
    ----------
    detector : Detector
        From :func:`get_detector`, or any object with ``detect(image)``.
    image : numpy.ndarray or None
        The frame (2-D uint8, uint16 or float in [0, 1]); may be None for a truth reader.
    sun_azimuth_image_rad : float, optional
        Direction towards the sun in the image, rad from +x towards +y (a navigation system
        knows it). Passed to detectors that use it (:func:`uses_sun`); None: they estimate it.
    truth_ellipses : array_like, shape (M, 5), optional
        The frame's true rims, px: what a truth reader detects from (required for one).
    image_shape : (int, int), optional
        ``(height, width)`` of the frame for a truth reader (default: ``image.shape``).
    seed : int
        The frame's seed for a truth reader's noise.
    view : lunanet.camera.SurfaceView, optional
        The frame's known pose, passed to detectors that use it (:func:`uses_view`; the
        foreshortening-aware ellipse limit of oblique frames); None: nothing is passed.

    Returns
    -------
    detections : list of Ellipse
    origin : numpy.ndarray of int or None
        For a truth reader, the true rim row of each detection (-1: injected); else None.

    Raises
    ------
    ConfigError
        A truth reader without ``truth_ellipses`` or a frame size.
    """
    if reads_truth(detector):
        if truth_ellipses is None:
            raise ConfigError(f"detector {getattr(detector, 'name', detector)!r} reads the "
                              "frame's true rims: give truth_ellipses")
        if image_shape is None:
            if image is None:
                raise ConfigError("a truth reader needs the frame size: give image_shape or "
                                  "the image")
            image_shape = tuple(np.shape(image)[:2])
        h, w = int(image_shape[0]), int(image_shape[1])
        return detector.detect_truth(truth_ellipses, seed=seed, width=w, height=h)
    if image is None:
        raise ConfigError(f"detector {getattr(detector, 'name', detector)!r} needs an image")
    kw: dict[str, Any] = {}
    if sun_azimuth_image_rad is not None and uses_sun(detector):
        kw["sun_azimuth_image_rad"] = float(sun_azimuth_image_rad)
    if view is not None and uses_view(detector):
        kw["view"] = view
    return list(detector.detect(image, **kw)), None
