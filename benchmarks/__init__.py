"""Speed and accuracy benchmarks (not tests): JSON out, a table printed.

Every script is run from the repository root as ``python -m benchmarks.<name>`` and writes its
JSON under ``benchmarks/results/`` (``DEFAULT_OUT`` of each module, ``--out``/``--json`` to
write elsewhere). The timing scripts are thin wrappers over the stages of
:mod:`lunanet.bench` (one timing helper, :func:`lunanet.bench.time_stage`, and one statistics
helper, :func:`lunanet.bench.summarize`); the studies (likeness, noise model, real geometry,
post-processing, probes) keep their analysis here and use the library for the rest.
"""

from pathlib import Path

#: Where every benchmark writes its JSON by default.
RESULTS_DIR = Path(__file__).resolve().parent / "results"


def run_main(main) -> None:
    """Run a benchmark's ``main()``; a :class:`lunanet.errors.ConfigError` (bad options or
    input) is printed as one line on stderr with exit status 2, not as a traceback."""
    import sys

    from lunanet.errors import ConfigError

    try:
        main()
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
