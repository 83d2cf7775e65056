"""Failure probes of the command line: what every expected failure does (issue 18).

Run: ``nice -n 10 python -m benchmarks.probe_failures [--src PATH] [--only SUBSTRING]
[--out benchmarks/results/probe_failures.json]``. ``--src`` runs the probes against another
source tree (e.g. ``git archive HEAD src | tar -x -C /tmp/head`` for the *before* figures).
Needs the catalogs (``LUNANET_DATA_DIR``). The read-only and full-disk probes mount small
tmpfs file systems and need root; without it they are skipped and counted as such.

Each probe runs ``python -m lunanet ...`` as a fresh process in a scratch folder and its
outcome is one of

* ``data loss``: a file the command must not touch (its input, a symbolic link or the file it
  points at, a FIFO, a protected file) changed, was replaced or is gone;
* ``uncaught``: exit status 1 with ``internal error`` (labelled "a bug"), a traceback, a
  signal, or a time-out;
* ``silent wrong``: exit status 0 but a wrong result (the detector probes: fewer than 70 % of
  the clean frame's detections found again, within 3 px and 25 % in radius; the others: the
  command should have refused, or its output is not what it claims);
* ``clear error``: exit status 2 and a one-line ``error: ...`` (or a usage error of the
  option parser) on stderr;
* ``correct``: exit status 0 and the right result.

Prints a table by kind and writes every probe's outcome, exit status, the last line of stderr
and its wall time to the JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUTCOMES = ("clear error", "correct", "uncaught", "silent wrong", "data loss", "skipped")


@dataclass
class Result:
    rc: int
    out: str
    err: str
    wall_s: float


@dataclass
class Probe:
    name: str
    kind: str
    run: Callable[[Path, Callable[..., Result]], tuple[str, str]]
    needs_root: bool = False
    tags: tuple[str, ...] = field(default_factory=tuple)


# --- helpers ---------------------------------------------------------------------------------


def _digest(p: Path) -> tuple:
    """What a path is: kind, link target, inode, content digest (never follows links)."""
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return ("missing",)
    if stat.S_ISLNK(st.st_mode):
        return ("link", os.readlink(p))
    if stat.S_ISREG(st.st_mode):
        return ("file", st.st_ino, hashlib.sha256(p.read_bytes()).hexdigest())
    if stat.S_ISDIR(st.st_mode):
        return ("dir", st.st_ino)
    return ("node", stat.S_IFMT(st.st_mode), st.st_ino)


def _clear(res: Result) -> bool:
    lines = [ln for ln in res.err.strip().splitlines() if ln.strip()]
    if res.rc != 2 or not lines or "Traceback" in res.err:
        return False
    if len(lines) == 1 and lines[0].startswith("error: "):
        return True
    return any("Error" in ln for ln in lines)  # the option parser's usage error (exit 2)


def classify(res: Result, watched: dict[Path, tuple], *, refuse: bool,
             ok: Callable[[], bool] | None = None) -> tuple[str, str]:
    """Outcome of one run; ``watched`` maps protected paths to their state before the run."""
    changed = [str(p.name) for p, before in watched.items() if _digest(p) != before]
    last = (res.err.strip().splitlines() or [""])[-1][:300]
    if changed:
        return "data loss", f"changed: {', '.join(changed)}; rc {res.rc}; {last}"
    if res.rc == 0:
        if refuse:
            return "silent wrong", "exit 0 where the command should refuse"
        if ok is not None and not ok():
            return "silent wrong", "exit 0 with a wrong result"
        return "correct", "exit 0"
    if _clear(res):
        return "clear error", last
    return "uncaught", f"rc {res.rc}; {last}"


def watch(*paths: Path) -> dict[Path, tuple]:
    return {p: _digest(p) for p in paths}


# --- frames and files the probes share ---------------------------------------------------------


class Fixtures:
    """Files made once: a rendered frame (8-bit), its variants, copies of the weights."""

    def __init__(self, base: Path, lunanet: Callable[..., Result], src: Path) -> None:
        import cv2

        self.base = base
        base.mkdir(parents=True, exist_ok=True)
        self.frame = base / "frame.png"
        r = lunanet("render", "--world", "synthetic", "--lat", "10", "--lon", "30", "--out",
                    str(self.frame), "--quiet", cwd=base)
        if r.rc != 0:
            raise SystemExit(f"cannot render the probe frame: {r.err}")
        img8 = cv2.imread(str(self.frame), cv2.IMREAD_UNCHANGED)
        self.img8 = img8
        self.f12 = base / "frame_12bit.png"  # 12-bit data in a 16-bit PNG
        cv2.imwrite(str(self.f12), np.round(img8.astype(np.float64) * 4095 / 255).astype(
            np.uint16))
        self.f16 = base / "frame_16bit_full.png"  # full-range 16-bit
        cv2.imwrite(str(self.f16), img8.astype(np.uint16) * 257)
        rng = np.random.default_rng(0)
        sp = img8.copy()
        idx = rng.choice(sp.size, int(round(0.005 * sp.size)), replace=False)
        sp.reshape(-1)[idx[: len(idx) // 2]] = 255
        sp.reshape(-1)[idx[len(idx) // 2:]] = 0
        self.fsp = base / "frame_salt_pepper.png"  # 0.5 % hot and dead pixels
        cv2.imwrite(str(self.fsp), sp)
        sp12 = np.round(sp.astype(np.float64) * 4095 / 255).astype(np.uint16)
        self.fsp12 = base / "frame_12bit_salt_pepper.png"
        cv2.imwrite(str(self.fsp12), sp12)
        weights = src / "lunanet" / "detect" / "weights" / "lunanet_unet.pt"
        self.weights = base / "w_copy.pt"
        shutil.copy(weights, self.weights)  # no sidecar beside it
        data = bytearray(weights.read_bytes())
        # 64 flipped bytes in the tensor data (the middle half of the archive)
        pos = np.random.default_rng(1).choice(np.arange(len(data) // 4, 3 * len(data) // 4),
                                              64, replace=False)
        for i in pos:
            data[i] ^= 0xFF
        self.flipped = base / "w_flipped.pt"
        self.flipped.write_bytes(bytes(data))
        self.truncated = base / "w_truncated.pt"
        self.truncated.write_bytes(weights.read_bytes()[: len(data) // 2])
        self.ref: dict[str, list[dict]] = {}
        for det in ("lunanet", "trinary"):
            j = base / f"ref_{det}.json"
            r = lunanet("detect", str(self.frame), "--detector", det, "--json", str(j),
                        "--quiet", cwd=base)
            self.ref[det] = json.loads(j.read_text())["detections"]


def found_again(ref: list[dict], got: list[dict]) -> float:
    """Share of the reference detections found again (centre 3 px, radius 25 %)."""
    if not ref:
        return 1.0
    hit = 0
    for e in ref:
        r = (e["a"] * e["b"]) ** 0.5
        for g in got:
            if (np.hypot(g["x"] - e["x"], g["y"] - e["y"]) <= 3.0
                    and abs((g["a"] * g["b"]) ** 0.5 / r - 1.0) <= 0.25):
                hit += 1
                break
    return hit / len(ref)


# --- the probes --------------------------------------------------------------------------------


def make_probes(fx: Fixtures, mounts: dict[str, Path | None]) -> list[Probe]:
    P: list[Probe] = []

    def add(name: str, kind: str, needs_root: bool = False):
        def deco(fn):
            P.append(Probe(name, kind, fn, needs_root))
            return fn
        return deco

    def copy_frame(d: Path, name: str = "v.png") -> Path:
        v = d / name
        shutil.copy(fx.frame, v)
        return v

    # ---- outputs that clobber what they point at
    @add("detect IMG --json IMG (output is the input)", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        w = watch(v)
        return classify(run("detect", str(v), "--detector", "trinary", "--json", str(v)), w,
                        refuse=True)

    @add("detect IMG --overlay IMG (output is the input)", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        w = watch(v)
        return classify(run("detect", str(v), "--detector", "trinary", "--overlay", str(v)), w,
                        refuse=True)

    @add("detect IMG --json HARDLINK-OF-IMG", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        h = d / "hard.json"
        os.link(v, h)
        w = watch(v)  # replacing the name h keeps v's data; writing the input's inode is wrong
        return classify(run("detect", str(v), "--detector", "trinary", "--json", str(h)), w,
                        refuse=True)

    @add("detect --json SYMLINK (to another file)", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        keep = d / "keep.txt"
        keep.write_text("precious\n")
        link = d / "out.json"
        link.symlink_to(keep)
        w = watch(keep, link)
        return classify(run("detect", str(v), "--detector", "trinary", "--json", str(link)), w,
                        refuse=True)

    @add("detect --overlay SYMLINK (to another file)", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        keep = d / "keep.png"
        shutil.copy(fx.frame, keep)
        link = d / "o.png"
        link.symlink_to(keep)
        w = watch(keep, link)
        return classify(run("detect", str(v), "--detector", "trinary", "--overlay", str(link)),
                        w, refuse=True)

    @add("detect --json FIFO (a non-regular file)", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        fifo = d / "pipe.json"
        os.mkfifo(fifo)
        w = watch(fifo)
        return classify(run("detect", str(v), "--detector", "trinary", "--json", str(fifo)), w,
                        refuse=True)

    @add("render --out F --mask F (two outputs, one file)", "output clobbers")
    def _(d, run):
        f = d / "f.png"
        res = run("render", "--world", "synthetic", "--lat", "10", "--lon", "30", "--out",
                  str(f), "--mask", str(f), "--quiet")
        return classify(res, {}, refuse=True)

    @add("navigate --config C --json C (output is the config)", "output clobbers")
    def _(d, run):
        c = d / "c.toml"
        c.write_text('frames = 3\n[world]\nkind = "synthetic"\n')
        w = watch(c)
        return classify(run("navigate", "--detector", "truth", "--config", str(c), "--json",
                            str(c), "--quiet"), w, refuse=True)

    @add("catalog info --data-dir D --json D/HeadCraters.csv (output over an input)",
         "output clobbers")
    def _(d, run):
        data = d / "cat"
        data.mkdir()
        src = Path(os.environ["LUNANET_DATA_DIR"])
        for n in ("HeadCraters.csv", "LROCCraters.csv"):
            shutil.copy(src / n, data / n)
            os.chmod(data / n, 0o644)
        w = watch(data / "HeadCraters.csv")
        return classify(run("catalog", "info", "--data-dir", str(data), "--json",
                            str(data / "HeadCraters.csv")), w, refuse=True)

    @add("detect --json DIR (an existing folder)", "output clobbers")
    def _(d, run):
        v = copy_frame(d)
        out = d / "adir"
        out.mkdir()
        (out / "x").write_text("x")
        w = watch(out, out / "x")
        return classify(run("detect", str(v), "--detector", "trinary", "--json", str(out)), w,
                        refuse=True)

    # ---- outputs that cannot be written
    @add("detect --json UNDER-A-FILE/d.json", "unwritable output")
    def _(d, run):
        v = copy_frame(d)
        f = d / "afile"
        f.write_text("x")
        w = watch(f)
        return classify(run("detect", str(v), "--detector", "trinary", "--json",
                            str(f / "d.json")), w, refuse=True)

    @add("render --out UNDER-A-FILE/f.png", "unwritable output")
    def _(d, run):
        f = d / "afile"
        f.write_text("x")
        w = watch(f)
        return classify(run("render", "--world", "synthetic", "--lat", "10", "--lon", "30",
                            "--out", str(f / "f.png"), "--quiet"), w, refuse=True)

    @add("montecarlo --out FILE (an existing file)", "unwritable output")
    def _(d, run):
        f = d / "run.txt"
        f.write_text("not a folder\n")
        w = watch(f)
        return classify(run("montecarlo", "--world", "synthetic", "--trajectories", "1",
                            "--frames", "2", "--detectors", "truth", "--brightness", "1.0",
                            "--workers", "1", "--out", str(f), "--quiet"), w, refuse=True)

    @add("train --out FILE --synthetic (an existing file)", "unwritable output")
    def _(d, run):
        f = d / "run.txt"
        f.write_text("not a folder\n")
        w = watch(f)
        return classify(run("train", "--synthetic", "--frames", "8", "--steps", "1",
                            "--width", "4", "--out", str(f), "--quiet"), w, refuse=True)

    @add("navigate --plot UNDER-A-FILE/p.png (after flying)", "unwritable output")
    def _(d, run):
        f = d / "afile"
        f.write_text("x")
        res = run("navigate", "--world", "synthetic", "--detector", "truth", "--frames", "20",
                  "--plot", str(f / "p.png"), "--quiet")
        o, note = classify(res, watch(f), refuse=True)
        return o, f"{note} ({res.wall_s:.1f} s)"

    ro, full = mounts.get("ro"), mounts.get("full")

    @add("detect --json READ-ONLY/d.json", "unwritable output", needs_root=True)
    def _(d, run):
        v = copy_frame(d)
        return classify(run("detect", str(v), "--detector", "trinary", "--json",
                            str(ro / "d.json")), {}, refuse=True)

    @add("render --out READ-ONLY/f.png", "unwritable output", needs_root=True)
    def _(d, run):
        return classify(run("render", "--world", "synthetic", "--lat", "10", "--lon", "30",
                            "--out", str(ro / "f.png"), "--quiet"), {}, refuse=True)

    @add("catalog info --json READ-ONLY/c.json", "unwritable output", needs_root=True)
    def _(d, run):
        return classify(run("catalog", "info", "--json", str(ro / "c.json"), "--quiet"), {},
                        refuse=True)

    @add("navigate --plot READ-ONLY/p.png (after flying)", "unwritable output",
         needs_root=True)
    def _(d, run):
        res = run("navigate", "--world", "synthetic", "--detector", "truth", "--frames", "20",
                  "--plot", str(ro / "p.png"), "--quiet")
        o, note = classify(res, {}, refuse=True)
        return o, f"{note} ({res.wall_s:.1f} s)"

    @add("detect --json FULL-DISK/d.json", "unwritable output", needs_root=True)
    def _(d, run):
        v = copy_frame(d)
        return classify(run("detect", str(v), "--detector", "trinary", "--json",
                            str(full / "d.json")), {}, refuse=True)

    @add("detect --overlay FULL-DISK/o.png", "unwritable output", needs_root=True)
    def _(d, run):
        v = copy_frame(d)
        return classify(run("detect", str(v), "--detector", "trinary", "--overlay",
                            str(full / "o.png")), {}, refuse=True)

    @add("render --out FULL-DISK/f.png", "unwritable output", needs_root=True)
    def _(d, run):
        return classify(run("render", "--world", "synthetic", "--lat", "10", "--lon", "30",
                            "--out", str(full / "f.png"), "--quiet"), {}, refuse=True)

    @add("navigate --json FULL-DISK/n.json (after flying)", "unwritable output",
         needs_root=True)
    def _(d, run):
        res = run("navigate", "--world", "synthetic", "--detector", "truth", "--frames", "20",
                  "--json", str(full / "n.json"), "--quiet")
        o, note = classify(res, {}, refuse=True)
        return o, f"{note} ({res.wall_s:.1f} s)"

    # ---- values out of range
    def value(name, *argv):
        @add(name, "bad value")
        def _(d, run):
            return classify(run(*argv), {}, refuse=True)

    syn = ("--world", "synthetic")
    place = ("--lat", "10", "--lon", "30")
    value("navigate --seed -1", "navigate", *syn, "--detector", "truth", "--frames", "3",
          "--seed", "-1", "--quiet")
    value("navigate --frames 0", "navigate", *syn, "--detector", "truth", "--frames", "0",
          "--quiet")
    value("render --mask-width 100000", "render", *syn, *place, "--mask-width", "100000",
          "--out", "f.png", "--quiet")
    value("render --mask-width 0", "render", *syn, *place, "--mask-width", "0", "--out",
          "f.png", "--quiet")
    value("render --seed -1", "render", *syn, *place, "--seed", "-1", "--out", "f.png",
          "--quiet")
    value("render --alt-km -5", "render", *syn, *place, "--alt-km", "-5", "--out", "f.png",
          "--quiet")
    value("render --brightness -1", "render", *syn, *place, "--brightness", "-1", "--out",
          "f.png", "--quiet")
    value("render --sun-el 0", "render", *syn, *place, "--sun-el", "0", "--out", "f.png",
          "--quiet")
    value("render --out f.jpg (not PNG)", "render", *syn, *place, "--out", "f.jpg", "--quiet")
    value("evaluate-detector --frames 0", "evaluate-detector", *syn, "--detector", "trinary",
          "--frames", "0", "--quiet")
    value("evaluate-matcher --frames -1", "evaluate-matcher", *syn, "--detector", "truth",
          "--frames", "-1", "--quiet")
    value("detect --detector nope", "detect", str(fx.frame), "--detector", "nope")
    value("bench --threads 0", "bench", "--quick", "--threads", "0", "--quiet")

    # ---- weights files
    @add("evaluate-detector --weights FLIPPED-64-BYTES (no sidecar)", "weights integrity")
    def _(d, run):
        return classify(run("evaluate-detector", *syn, "--detector", "lunanet", "--frames",
                            "2", "--weights", str(fx.flipped), "--quiet"), {}, refuse=True)

    @add("detect --weights FLIPPED-64-BYTES (no sidecar)", "weights integrity")
    def _(d, run):
        return classify(run("detect", str(fx.frame), "--weights", str(fx.flipped), "--quiet"),
                        {}, refuse=True)

    @add("evaluate-detector --weights TRUNCATED", "weights integrity")
    def _(d, run):
        return classify(run("evaluate-detector", *syn, "--detector", "lunanet", "--frames",
                            "2", "--weights", str(fx.truncated), "--quiet"), {}, refuse=True)

    @add("evaluate-detector --weights DIR", "weights integrity")
    def _(d, run):
        return classify(run("evaluate-detector", *syn, "--detector", "lunanet", "--frames",
                            "2", "--weights", str(d), "--quiet"), {}, refuse=True)

    @add("detect --weights INTACT-COPY (no sidecar)", "weights integrity")
    def _(d, run):
        # the shipped lunanet-unet/1 file has no checksum of its own: refusing it is correct
        # (it cannot be told from a corrupt copy); an embedded-digest file loads (see tests)
        j = d / "d.json"
        res = run("detect", str(fx.frame), "--weights", str(fx.weights), "--json", str(j),
                  "--quiet")
        if res.rc == 0:
            got = json.loads(j.read_text())["detections"]
            return ("correct" if found_again(fx.ref["lunanet"], got) >= 0.99 else
                    "silent wrong"), "loaded"
        return classify(res, {}, refuse=True)

    # ---- detector input
    def det_probe(name, det, path):
        @add(name, "detector input")
        def _(d, run):
            j = d / "d.json"
            res = run("detect", str(path), "--detector", det, "--json", str(j), "--quiet")
            got = json.loads(j.read_text())["detections"] if res.rc == 0 else []
            share = found_again(fx.ref[det], got)
            o, note = classify(res, {}, refuse=False, ok=lambda: share >= 0.7)
            return o, (f"{len(got)} detections vs {len(fx.ref[det])} on the 8-bit frame, "
                       f"{share:.0%} found again; {note}")

    for det in ("trinary", "lunanet"):
        det_probe(f"{det}: 12-bit data in a 16-bit PNG", det, fx.f12)
        det_probe(f"{det}: 0.5 % salt and pepper", det, fx.fsp)
        det_probe(f"{det}: 12-bit + 0.5 % salt and pepper", det, fx.fsp12)
        det_probe(f"{det}: full-range 16-bit PNG", det, fx.f16)

    @add("detect TRUNCATED-PNG", "detector input")
    def _(d, run):
        t = d / "t.png"
        t.write_bytes(fx.frame.read_bytes()[:300])
        return classify(run("detect", str(t), "--detector", "trinary"), {}, refuse=True)

    @add("detect COLOUR-PNG", "detector input")
    def _(d, run):
        import cv2

        c = d / "c.png"
        cv2.imwrite(str(c), np.dstack([fx.img8] * 3))
        return classify(run("detect", str(c), "--detector", "trinary"), {}, refuse=True)

    @add("detect FOLDER", "detector input")
    def _(d, run):
        return classify(run("detect", str(d), "--detector", "trinary"), {}, refuse=True)

    return P


# --- running -------------------------------------------------------------------------------


def _mount(path: Path, *, size: str, readonly: bool, fill: bool) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                      capture_output=True).returncode != 0:
        return False
    if fill:
        fd = os.open(path / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while os.write(fd, b"\0" * 4096):
                pass
        except OSError:
            pass
        finally:
            os.close(fd)
    if readonly:
        subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--src", type=Path, default=ROOT / "src")
    ap.add_argument("--only", default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--timeout", type=float, default=180.0)
    args = ap.parse_args(argv)
    src = args.src.resolve()
    env = {**os.environ, "PYTHONPATH": str(src), "LUNANET_DEBUG": ""}
    env.pop("LUNANET_DEBUG")

    def lunanet(*a: str, cwd: Path | None = None) -> Result:
        t0 = time.perf_counter()
        try:
            p = subprocess.run([sys.executable, "-m", "lunanet", *a], cwd=cwd, env=env,
                               capture_output=True, text=True, timeout=args.timeout)
            rc, out, err = p.returncode, p.stdout, p.stderr
        except subprocess.TimeoutExpired:
            rc, out, err = -1, "", "time-out"
        return Result(rc, out, err, time.perf_counter() - t0)

    scratch = Path(tempfile.mkdtemp(prefix="lunanet-probes-"))
    mounts: dict[str, Path | None] = {"ro": None, "full": None}
    is_root = hasattr(os, "geteuid") and os.geteuid() == 0
    rows = []
    try:
        if is_root:
            for key, ro, fill in (("ro", True, False), ("full", False, True)):
                m = scratch / f"mnt_{key}"
                if _mount(m, size="256k", readonly=ro, fill=fill):
                    mounts[key] = m
        fx = Fixtures(scratch / "fixtures", lunanet, src)
        for i, probe in enumerate(make_probes(fx, mounts)):
            if args.only and args.only not in probe.name:
                continue
            if probe.needs_root and (mounts["ro"] is None or mounts["full"] is None):
                rows.append({"name": probe.name, "kind": probe.kind, "outcome": "skipped",
                             "note": "needs root (tmpfs mounts)"})
                continue
            d = scratch / f"p{i:02d}"
            d.mkdir()

            def run(*a: str, _d: Path = d) -> Result:
                return lunanet(*a, cwd=_d)

            t0 = time.perf_counter()
            outcome, note = probe.run(d, run)
            rows.append({"name": probe.name, "kind": probe.kind, "outcome": outcome,
                         "note": note, "wall_s": round(time.perf_counter() - t0, 2)})
            print(f"{outcome:<13} {probe.kind:<18} {probe.name}  [{note[:140]}]", flush=True)
    finally:
        for m in mounts.values():
            if m is not None:
                subprocess.run(["umount", str(m)], capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)
    kinds = sorted({r["kind"] for r in rows}, key=[r["kind"] for r in rows].index)
    table = {k: {o: sum(1 for r in rows if r["kind"] == k and r["outcome"] == o)
                 for o in OUTCOMES} for k in kinds}
    table["all"] = {o: sum(t[o] for t in table.values()) for o in OUTCOMES}
    w = max(len(k) for k in table)
    print("\n" + f"{'kind':<{w}}  probes  " + "  ".join(f"{o:>12}" for o in OUTCOMES))
    for k, t in table.items():
        print(f"{k:<{w}}  {sum(t.values()):>6}  " + "  ".join(f"{t[o]:>12}" for o in OUTCOMES))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"src": str(src), "table": table, "probes": rows},
                                       indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
