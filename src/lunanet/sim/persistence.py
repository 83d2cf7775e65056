"""Persistence of a Monte Carlo run: one folder per run, one atomic pair of files per trial.

Layout of a run folder ``DIR``::

    DIR/config.toml            the ScenarioConfig of the run, first line "# digest: <sha256>"
    DIR/trials/<stem>.npz      the per-frame arrays of one trial (TrialResult.ARRAY_FIELDS)
    DIR/trials/<stem>.json     its scalars, the SHA-256 of the .npz bytes, the config digest,
                               the fingerprint of the detector that made it, and a checksum
                               over the JSON content itself

The config digest covers the scenario; the detector fingerprint
(:func:`lunanet.detect.registry.detector_fingerprint`: for LunaNet the weights file's SHA-256
and its post-processing settings) covers what the scenario does not name. A store opened with
``fingerprints`` refuses a folder holding trials of another detector model
(:meth:`RunStore.scan` raises :class:`ConfigError`): one run never mixes two models. Trial
records written before fingerprints were recorded carry none; they are accepted unless the
detector's input files (the weights) changed after the record was written, which is then
refused the same way.

A trial is *finished* when its JSON exists and verifies: the JSON parses, its own checksum
matches, its key and config digest are the run's, the .npz exists with the recorded SHA-256 and
holds every array. Both files are written to a temporary file in the same folder, flushed to
disk and renamed over the final name (:func:`lunanet.files.atomic_write_bytes`, re-exported
here; ``os.replace`` is atomic on POSIX and Windows), the .npz first and the JSON last, so the
JSON is the commit marker: a run killed at any instant leaves either a finished trial or one
that is detected as unfinished and run again.

A store opened with ``lock=True`` (what :func:`lunanet.sim.montecarlo.run_montecarlo` does)
holds ``DIR/.lock`` (:class:`lunanet.files.FolderLock`) from before it reads the config until
:meth:`RunStore.close`: a second run into the same folder is refused at once, naming the
holder's pid, instead of doing all the work again beside the first. Only a locked store removes
temporary files left by a killed run, and only those older than its lock: never a file that
another writer is about to rename.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lunanet.errors import ConfigError
from lunanet.files import FolderLock, atomic_write_bytes
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig, load_config

__all__ = [
    "FORMAT_VERSION",
    "RunStore",
    "TrialKey",
    "atomic_write_bytes",
    "trial_key",
    "trial_stem",
    "trials_equal",
]

FORMAT_VERSION = 1
_DIGEST_PREFIX = "# digest: "

TrialKey = tuple[str, float, int]
"""``(detector, brightness, seed)``: the identity of a trial inside a run."""


def trial_key(result: TrialResult) -> TrialKey:
    """The ``(detector, brightness, seed)`` key of a trial result."""
    return (str(result.detector), float(result.brightness), int(result.seed))


def trial_stem(key: TrialKey) -> str:
    """File name stem of a trial, e.g. ``lunanet__b1p3__s000007``.

    The brightness is written with ``repr`` (shortest exact round trip of the float), with
    ``.`` and ``-`` replaced, so two different brightness levels never share a file.
    """
    detector, brightness, seed = key
    b = repr(float(brightness)).replace(".", "p").replace("-", "m").replace("+", "")
    return f"{detector}__b{b}__s{int(seed):06d}"


def _jsonable(value: Any) -> Any:
    """Plain JSON types for ``meta`` values (numpy scalars and arrays, tuples, paths)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"trial meta value {value!r} of type {type(value).__name__} is not JSON data")


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def trials_equal(a: TrialResult, b: TrialResult, *, ignore: Iterable[str] = ("elapsed_s",)) -> bool:
    """Whether two trials hold the same results, bit for bit (arrays: values, dtype, shape).

    ``ignore`` names scalar fields left out of the comparison; by default the wall time,
    which differs between two runs of the same pure trial.
    """
    skip = set(ignore)
    for name in TrialResult.ARRAY_FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        if x.dtype != y.dtype or x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            return False
    sa = {k: v for k, v in a.scalars().items() if k not in skip}
    sb = {k: v for k, v in b.scalars().items() if k not in skip}
    return _canonical(_jsonable(sa)) == _canonical(_jsonable(sb))


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def _check_valid(config: ScenarioConfig) -> None:
    """Refuse a config that would not read back from its own ``config.toml``.

    A :class:`ScenarioConfig` made without validation (``model_construct``, ``model_copy``
    with ``update``) could otherwise leave a ``config.toml`` that no later run can open, and
    that refuses the corrected config as "a different config".
    """
    if not isinstance(config, ScenarioConfig):
        raise ConfigError(f"config must be a ScenarioConfig; got {type(config).__name__}")
    try:
        again = ScenarioConfig.from_dict(tomllib.loads(config.to_toml()))
    except (ValueError, TypeError) as exc:  # ConfigError is a ValueError
        raise ConfigError(f"{exc}; nothing was written") from None
    if again.digest() != config.digest():
        raise ConfigError("the config does not survive its own TOML round trip (made without "
                          "validation?); build it with load_config or ScenarioConfig.from_dict")


def _config_differences(old: ScenarioConfig, new: ScenarioConfig) -> list[str]:
    a = _flatten(old.model_dump(mode="json"))
    b = _flatten(new.model_dump(mode="json"))
    changed = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in changed]


class RunStore:
    """The folder of one Monte Carlo run: its config and its finished trials.

    Parameters
    ----------
    out_dir
        Run folder; created when missing.
    config
        Configuration of the run. When ``out_dir/config.toml`` exists it must describe the same
        configuration (same :meth:`ScenarioConfig.digest`), otherwise :class:`ConfigError` is
        raised and nothing is written: two configurations are never mixed in one folder.
        When it does not exist it is written (atomically).
    fingerprints
        Detector name -> fingerprint of the detector this run uses
        (:func:`lunanet.detect.registry.detector_fingerprint`). Written into every trial saved
        and checked against every trial found by :meth:`scan`. None (for reports, or trial
        functions that are not the registry's detectors): nothing is recorded or checked.
    changed_at
        Detector name -> when its input files last changed (POSIX s, e.g. the weights file's
        mtime). A trial record without a fingerprint (written before they were recorded) is
        accepted for a detector that is not in it, or was written after that time.
    identities
        Detector name -> ``{"aliases": [...], "arithmetic": ...}``
        (:func:`lunanet.sim.montecarlo.detector_identities`): trials recorded with one of the
        aliases (older fingerprints of the same model) are this model's, and each trial saved
        records the arithmetic that made it (``detector_arithmetic``), so a run resumed on
        another kind of CPU says which trials came from which.
    lock
        Hold ``out_dir/.lock`` until :meth:`close` (a run that writes trials): taken before the
        config is read, so that two runs never both start in one folder; then the temporary
        files older than the lock (left by a killed run) are removed. A
        :class:`~lunanet.files.FolderLock` of ``out_dir`` already acquired is taken over (and
        released by :meth:`close`). False (reports, readers): no lock, nothing removed.

    Raises
    ------
    ConfigError
        The folder holds a run of another configuration, or its ``config.toml`` is unreadable.
    OutputError
        ``lock`` and another process holds the folder's lock (the message names its pid).
    """

    def __init__(self, out_dir: str | Path, config: ScenarioConfig, *,
                 fingerprints: Mapping[str, str] | None = None,
                 changed_at: Mapping[str, float | None] | None = None,
                 identities: Mapping[str, Mapping[str, Any]] | None = None,
                 lock: bool | FolderLock = False) -> None:
        self.out_dir = Path(out_dir)
        self._lock: FolderLock | None = lock if isinstance(lock, FolderLock) else None
        try:
            _check_valid(config)  # before anything is read or written in the folder
        except BaseException:
            self.close()
            raise
        if lock is True:
            self._lock = self.folder_lock(self.out_dir).acquire()
        self.identities = {str(k): dict(v) for k, v in (identities or {}).items()}
        try:
            self._open(config, fingerprints, changed_at)
        except BaseException:
            self.close()
            raise

    def _open(self, config: ScenarioConfig, fingerprints: Mapping[str, str] | None,
              changed_at: Mapping[str, float | None] | None) -> None:
        self.config = config
        self.fingerprints = None if fingerprints is None else \
            {str(k): str(v) for k, v in fingerprints.items()}
        self.changed_at = {str(k): float(v) for k, v in (changed_at or {}).items()
                           if v is not None}
        self.digest = config.digest()
        self.trials_dir = self.out_dir / "trials"
        existing = self.read_config(self.out_dir)
        if existing is not None and existing.world.kind != config.world.kind:
            raise ConfigError(
                f"{self.out_dir} holds a run in the {existing.world.kind} world and this config "
                f"asks for the {config.world.kind} world; one run never mixes worlds: pass "
                f"--world {existing.world.kind} to resume it, or use another --out folder"
            )
        if existing is not None and existing.digest() != self.digest:
            diffs = _config_differences(existing, config)
            shown = "; ".join(diffs[:6]) + ("; ..." if len(diffs) > 6 else "")
            raise ConfigError(
                f"{self.out_dir} holds a run of a different config (differences: {shown}); "
                "use another --out folder, or delete this one to start over"
            )
        self.trials_dir.mkdir(parents=True, exist_ok=True)
        if existing is None:
            text = f"{_DIGEST_PREFIX}{self.digest}\n" + config.to_toml()
            atomic_write_bytes(self.config_path(self.out_dir), text.encode())
        if self._lock is not None:
            self._remove_stale_temporaries(self._lock.acquired_at)

    # -- lock ---------------------------------------------------------------------------------

    @staticmethod
    def check_config(config: ScenarioConfig) -> None:
        """Refuse (:class:`ConfigError`) a config that would not read back from its own
        ``config.toml``; what the constructor checks before it touches the folder."""
        _check_valid(config)

    @staticmethod
    def folder_lock(out_dir: str | Path) -> FolderLock:
        """The (not yet acquired) lock of a run folder: ``out_dir/.lock``."""
        return FolderLock(out_dir, what="another Monte Carlo run")

    @staticmethod
    def claim_folder(out_dir: str | Path) -> FolderLock:
        """Claim a run folder for a run that writes trials (the output-folder policy of
        :func:`lunanet.outputs.claim_run_folder`): a new folder (absent or empty) or one
        holding a Monte Carlo run (``config.toml``; the constructor then checks that it is this
        config) is locked and returned; a folder holding anything else (someone's
        ``report.html``, a training run) is refused, untouched.

        Returns
        -------
        FolderLock
            The folder's lock, acquired (pass it as ``lock``).

        Raises
        ------
        OutputError
            The folder holds other files (the message names them), or another run holds it.
        """
        from lunanet.outputs import claim_run_folder

        return claim_run_folder(out_dir, kind="Monte Carlo run", markers=("config.toml",),
                                own=("trials",)).lock

    @property
    def locked(self) -> bool:
        """Whether this store holds the folder's lock."""
        return self._lock is not None and self._lock.locked

    def close(self) -> None:
        """Give back the folder's lock (if held); the store can still be read."""
        lock, self._lock = self._lock, None
        if lock is not None:
            lock.release()

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- config -------------------------------------------------------------------------------

    @staticmethod
    def config_path(out_dir: str | Path) -> Path:
        return Path(out_dir) / "config.toml"

    @classmethod
    def read_config(cls, out_dir: str | Path) -> ScenarioConfig | None:
        """The config saved in a run folder, or ``None`` when the folder has none.

        Raises
        ------
        ConfigError
            ``config.toml`` exists but is not valid, or does not match the digest written in it.
        """
        path = cls.config_path(out_dir)
        if not path.is_file():
            return None
        try:
            first = path.read_text().splitlines()[0] if path.stat().st_size else ""
            # Folders written before the world switch name no world kind: they are synthetic.
            cfg = load_config(path, missing_world_kind="synthetic")
        except (ConfigError, UnicodeDecodeError, OSError) as exc:
            raise ConfigError(
                f"{path} cannot be read as a run config ({exc}); "
                "the folder is damaged or not a LunaNet run: use another --out folder"
            ) from None
        if first.startswith(_DIGEST_PREFIX) and first[len(_DIGEST_PREFIX):].strip() != cfg.digest():
            raise ConfigError(
                f"{path} was edited after the run started (its digest no longer matches); "
                "restore it or use another --out folder"
            )
        return cfg

    @classmethod
    def open_existing(cls, out_dir: str | Path) -> RunStore:
        """Open a run folder with the config saved in it (for reports).

        Raises
        ------
        ConfigError
            The folder holds no ``config.toml``.
        """
        cfg = cls.read_config(out_dir)
        if cfg is None:
            raise ConfigError(f"{out_dir} is not a Monte Carlo run folder (no config.toml)")
        return cls(out_dir, cfg)

    # -- keys ---------------------------------------------------------------------------------

    def keys(self) -> list[TrialKey]:
        """Every trial of the run, sorted by ``(detector, brightness, seed)``."""
        return self.config.trial_keys()

    def paths(self, key: TrialKey) -> tuple[Path, Path]:
        """``(json_path, npz_path)`` of a trial."""
        stem = trial_stem(key)
        return self.trials_dir / f"{stem}.json", self.trials_dir / f"{stem}.npz"

    # -- write --------------------------------------------------------------------------------

    def save(self, result: TrialResult) -> TrialKey:
        """Write one finished trial atomically (arrays first, the JSON commit marker last).

        Raises
        ------
        ValueError
            The trial is not one of this run's keys.
        """
        key = trial_key(result)
        if key not in set(self.keys()):
            raise ValueError(f"trial {key} is not part of this run (detector, brightness, seed)")
        json_path, npz_path = self.paths(key)
        buf = io.BytesIO()
        np.savez(buf, **{name: np.asarray(getattr(result, name)) for name in
                         TrialResult.ARRAY_FIELDS})
        npz_bytes = buf.getvalue()
        atomic_write_bytes(npz_path, npz_bytes)
        scalars = _jsonable(result.scalars())
        if "brightness" in scalars:
            scalars["brightness"] = float(scalars["brightness"])
        record = {
            "format": FORMAT_VERSION,
            "key": {"detector": key[0], "brightness": key[1], "seed": key[2]},
            "config_digest": self.digest,
            "detector_fingerprint": (self.fingerprints or {}).get(key[0]),
            "detector_arithmetic": self.identities.get(key[0], {}).get("arithmetic"),
            "arrays_file": npz_path.name,
            "arrays_sha256": _sha256(npz_bytes),
            "scalars": scalars,
        }
        record["checksum"] = _sha256(_canonical(record))
        atomic_write_bytes(json_path, (json.dumps(record, indent=1) + "\n").encode())
        return key

    # -- read ---------------------------------------------------------------------------------

    def load(self, key: TrialKey) -> TrialResult:
        """Read and verify one trial.

        Raises
        ------
        FileNotFoundError
            The trial has not finished (no JSON commit marker).
        ValueError
            The files exist but fail verification (truncated, corrupted, another run's).
        """
        return self._load(key)[0]

    def _load(self, key: TrialKey) -> tuple[TrialResult, dict[str, Any]]:
        """:meth:`load`, with the verified JSON record."""
        json_path, npz_path = self.paths(key)
        if not json_path.is_file():
            raise FileNotFoundError(json_path)
        try:
            record = json.loads(json_path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{json_path.name}: not valid JSON ({exc})") from None
        if not isinstance(record, dict):
            raise ValueError(f"{json_path.name}: not a trial record")
        checksum = record.pop("checksum", None)
        if checksum != _sha256(_canonical(record)):
            raise ValueError(f"{json_path.name}: checksum mismatch (file corrupted)")
        if record.get("format") != FORMAT_VERSION:
            raise ValueError(f"{json_path.name}: format {record.get('format')!r} is not "
                             f"{FORMAT_VERSION}")
        if record.get("config_digest") != self.digest:
            raise ValueError(f"{json_path.name}: belongs to another config")
        k = record.get("key", {})
        if (k.get("detector"), k.get("brightness"), k.get("seed")) != key:
            raise ValueError(f"{json_path.name}: holds trial {k}, not {key}")
        if not npz_path.is_file():
            raise ValueError(f"{npz_path.name}: missing")
        npz_bytes = npz_path.read_bytes()
        if _sha256(npz_bytes) != record.get("arrays_sha256"):
            raise ValueError(f"{npz_path.name}: SHA-256 mismatch (truncated or corrupted)")
        try:
            with np.load(io.BytesIO(npz_bytes), allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in TrialResult.ARRAY_FIELDS}
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{npz_path.name}: unreadable arrays ({exc})") from None
        scalars = dict(record["scalars"])
        return TrialResult(**scalars, **arrays), record

    def _fingerprint_problem(self, key: TrialKey, recorded: Any, json_path: Path) -> str | None:
        """Why a verified trial was made by another detector model than this run's, or None."""
        if self.fingerprints is None or key[0] not in self.fingerprints:
            return None
        want = self.fingerprints[key[0]]
        if recorded is None:
            changed = self.changed_at.get(key[0])
            if changed is not None and json_path.stat().st_mtime < changed:
                return "its input files (weights) changed after trials written without a " \
                       "detector fingerprint"
            return None
        aliases = self.identities.get(key[0], {}).get("aliases", ())
        if recorded != want and recorded not in aliases:
            return f"fingerprint {str(recorded)[:12]}... of its trials, {want[:12]}... now"
        return None

    def scan(self) -> tuple[dict[TrialKey, TrialResult], dict[TrialKey, str]]:
        """Finished trials and damaged ones.

        Returns
        -------
        done
            Verified trials by key.
        damaged
            Keys whose files exist but fail verification, with the reason. Trials with no
            files at all are in neither mapping.

        Raises
        ------
        ConfigError
            The store has ``fingerprints`` and some verified trials were made by another
            detector model (the message names the detectors): nothing is removed.
        """
        done: dict[TrialKey, TrialResult] = {}
        damaged: dict[TrialKey, str] = {}
        changed: dict[str, tuple[int, str]] = {}
        for key in self.keys():
            json_path, npz_path = self.paths(key)
            if not json_path.exists():
                continue
            try:
                done[key], record = self._load(key)
            except (ValueError, OSError, TypeError) as exc:
                damaged[key] = str(exc)
                continue
            problem = self._fingerprint_problem(key, record.get("detector_fingerprint"),
                                                json_path)
            if problem is not None:
                n, first = changed.get(key[0], (0, problem))
                changed[key[0]] = (n + 1, first)
        if changed:
            what = "; ".join(f"detector {d!r} changed since {n} of its trials were made ({why})"
                             for d, (n, why) in sorted(changed.items()))
            raise ConfigError(
                f"{self.out_dir}: {what}; one run never mixes two detector models (new weights, "
                f"threshold or settings): use another --out folder, or delete {self.out_dir} "
                "to start over"
            )
        return done, damaged

    def discard(self, key: TrialKey) -> None:
        """Remove a trial's files (the JSON marker first), so that it will be run again."""
        for path in self.paths(key):
            path.unlink(missing_ok=True)

    def load_all(self) -> list[TrialResult]:
        """Every trial of the run, verified, sorted by ``(detector, brightness, seed)``.

        Raises
        ------
        ConfigError
            Some trials are missing or damaged (the run is not complete: run it again).
        """
        done, damaged = self.scan()
        missing = [k for k in self.keys() if k not in done]
        if missing:
            raise ConfigError(
                f"{self.out_dir} is incomplete: {len(missing)} of {len(self.keys())} trials "
                f"missing or damaged (first: {missing[0]}); run the same montecarlo command again "
                "to finish it"
            )
        return [done[k] for k in self.keys()]

    def _remove_stale_temporaries(self, before: float | None) -> None:
        """Remove the temporary files of writes that never finished (a killed run), in the
        folder and in ``trials/``: only files last changed before ``before`` (POSIX s; the
        lock's time), so that no write in progress loses its file. Called under the lock."""
        if before is None:
            return
        for folder in (self.out_dir, self.trials_dir):
            for tmp in folder.glob(".*.tmp"):
                try:
                    if tmp.is_file() and not tmp.is_symlink() and os.lstat(tmp).st_mtime < before:
                        tmp.unlink()
                except OSError:  # gone meanwhile, or not ours to remove: leave it
                    pass
