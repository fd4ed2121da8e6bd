"""Orchestration: scenes, sweeps, storage, fitting, analysis (built on kernels/).

The version below is the package's one version (pyproject.toml reads it)."""
__version__ = "0.1.0"


def write_reference(text: str, argv: list) -> None:
    """The generated field references' command line (``python -m sweep.engine.schema [FILE]``,
    ``python -m sweep.scenes [FILE]``): ``text`` to FILE, or to standard output."""
    import argparse
    import sys

    # argparse, not argv[1]: "--help" once went into a file named "--help" in the checkout
    ap = argparse.ArgumentParser(description="Write the generated field reference (Markdown).")
    ap.add_argument("file", nargs="?", help="where to write it (default: standard output)")
    args = ap.parse_args(argv[1:])
    if args.file:
        with open(args.file, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
