"""Orchestration: scenes, sweeps, storage, fitting, analysis (built on kernels/).

The version below is the package's one version (pyproject.toml reads it)."""
__version__ = "0.1.0"


def write_reference(text: str, argv: list) -> None:
    """The generated field references' command line (``python -m sweep.engine.schema [FILE]``,
    ``python -m sweep.scenes [FILE]``): ``text`` to FILE, or to standard output."""
    import sys

    if len(argv) > 1:
        with open(argv[1], "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
