"""One progress display for every phase of a command: set-up checks, the grid, the budget mesh,
the refinement, the fit intervals, each analysis.

Every phase is a tqdm bar in one format: the phase's name in words (never a cut spec name),
the count done of its total with its unit, the rate, the time spent and the time left. It
goes to standard error and is shown only on a terminal (``disable=None``: an overnight log
written to a file gets no carriage-return noise), and never with ``quiet``.
"""
from __future__ import annotations

from tqdm import tqdm

#: the phase names are padded to this width, so that the bars of a command line up
PHASE_WIDTH = 12
BAR_FORMAT = ("{desc} {percentage:3.0f}%|{bar:24}| {n_fmt}/{total_fmt} {unit} "
              "[{elapsed} spent, {remaining} left, {rate_fmt}]{postfix}")


def bar(phase: str, total: int, unit: str, quiet: bool = False, initial: int = 0) -> tqdm:
    """A phase's bar: ``total`` items of ``unit`` ('pt', 'fit', 'check', 'run'), ``initial``
    already done (a resumed grid). Closed by the caller (or used as a context manager). A phase
    with nothing to do (``total`` 0) shows nothing."""
    return tqdm(total=total, initial=initial, unit=unit, desc=f"{phase:<{PHASE_WIDTH}}", bar_format=BAR_FORMAT,
                disable=True if quiet or total == 0 else None, smoothing=0.05, dynamic_ncols=True, leave=True)


class Steps:
    """A phase of a few named steps of unequal cost (the set-up's checks): a bar counting them,
    the step under way shown after it. ``with Steps('set-up', 6, quiet) as s: s.start('mesh
    check'); ...``; the bar ends full however many of the planned steps ran."""

    def __init__(self, phase: str, total: int, quiet: bool = False):
        self._bar = bar(phase, total, "checks", quiet)
        self._open = False

    def start(self, step: str) -> None:
        if self._open:
            self._bar.update(1)
        self._open = True
        self._bar.set_postfix_str(step, refresh=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is None:
            self._bar.set_postfix_str("done", refresh=False)
            self._bar.update(max(self._bar.total - self._bar.n, 0))
        else:           # a refused spec: its one-line error alone, no half bar above it
            self._bar.leave = False
        self._bar.close()
        return False


def counted(items, phase: str, unit: str, quiet: bool = False):
    """Iterate over ``items`` (a sequence), the phase's bar counting them (a study's sweeps)."""
    items = list(items)
    with bar(phase, len(items), unit, quiet) as b:
        for x in items:
            yield x
            b.update(1)
