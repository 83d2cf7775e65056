"""Every default written once (issue 29): an AST scan of the package for second copies.

The world kinds are listed only by :class:`lunanet.worldkind.WorldKind`; no module writes its
own tuple, list or set (or ``Literal[...]``) of two or more of their spellings.
"""

from __future__ import annotations

import ast
from pathlib import Path

import lunanet
from lunanet.worldkind import WORLD_KINDS, WorldKind

PACKAGE = Path(lunanet.__file__).resolve().parent


def _kind_lists(tree: ast.AST) -> list[int]:
    """Line numbers of literal collections naming two or more world kinds."""
    found = set()
    for node in ast.walk(tree):
        elts = None
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            elts = node.elts
        elif isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Tuple):
            elts = node.slice.elts  # Literal["real", "synthetic", ...]
        if not elts:
            continue
        names = {e.value for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
        if len(names & set(WORLD_KINDS)) >= 2:
            found.add(node.lineno)
    return sorted(found)


def test_the_world_kinds_are_listed_once():
    copies = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = _kind_lists(ast.parse(path.read_text(), filename=str(path)))
        if lines:
            copies[str(path.relative_to(PACKAGE))] = lines
    assert copies == {}, f"second lists of the world kinds: {copies}"


def _altitude_ranges(tree: ast.AST) -> list[int]:
    """Line numbers of the literal pair (80, 120) km."""
    return sorted({n.lineno for n in ast.walk(tree) if isinstance(n, ast.Tuple)
                   and [getattr(e, "value", None) for e in n.elts] in ([80.0, 120.0], [80, 120])})


def test_the_default_altitude_range_is_written_once():
    from lunanet.orbit import DEFAULT_ALT_KM

    assert DEFAULT_ALT_KM == (80.0, 120.0)
    copies = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = _altitude_ranges(ast.parse(path.read_text(), filename=str(path)))
        if lines:
            copies[str(path.relative_to(PACKAGE))] = lines
    assert list(copies) == ["orbit.py"] and len(copies["orbit.py"]) == 1, copies
    assert _altitude_ranges(ast.parse("f(alt=(80.0, 120.0))")) == [1]


def _noise_defaults(tree: ast.AST) -> list[int]:
    """Line numbers of parameters named ``*noise_px`` defaulting to the literal 0.75."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.arguments):
            pos = node.posonlyargs + node.args
            pairs = list(zip(pos[len(pos) - len(node.defaults):], node.defaults, strict=True))
            pairs += [(a, d) for a, d in zip(node.kwonlyargs, node.kw_defaults, strict=True)
                      if d is not None]
            found += [d.lineno for a, d in pairs if a.arg.endswith("noise_px")
                      and isinstance(d, ast.Constant) and d.value == 0.75]
    return found


def test_the_truth_detectors_noise_is_written_once():
    """0.75 px is a default only as lunanet.detect.truth.TRUTH_NOISE_PX."""
    from lunanet.detect.truth import TRUTH_NOISE_PX, TruthDetector

    assert TruthDetector().noise_px == TRUTH_NOISE_PX == 0.75
    copies = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = _noise_defaults(ast.parse(path.read_text(), filename=str(path)))
        if lines:
            copies[str(path.relative_to(PACKAGE))] = lines
    assert copies == {}, f"second defaults of the truth noise: {copies}"
    assert _noise_defaults(ast.parse("def f(a, truth_noise_px=0.75): pass")) == [1]
    assert _noise_defaults(ast.parse("def f(*, noise_px=0.75, b=1): pass")) == [1]


def test_the_scan_finds_a_copy():
    assert _kind_lists(ast.parse('KINDS = ("real", "synthetic")')) == [1]
    assert _kind_lists(ast.parse('x: Literal["wac", "real"] = "real"')) == [1]
    assert _kind_lists(ast.parse('x = ("real", "other")')) == []


def test_a_kind_is_its_spelling():
    import json

    from lunanet.worldkind import world_kind_of

    assert WorldKind.REAL == "real" and f"{WorldKind.WAC}" == "wac"
    assert json.dumps({"kind": WorldKind.SYNTHETIC}) == '{"kind": "synthetic"}'
    assert world_kind_of(" Real ") is WorldKind.REAL
    assert world_kind_of(object()) is WorldKind.SYNTHETIC
    import pytest

    from lunanet.errors import ConfigError

    with pytest.raises(ConfigError, match="accepted: real, synthetic, wac"):
        world_kind_of("moon")
