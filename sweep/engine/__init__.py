"""The engine: spec reading and planning, evaluation, storage, fitting, the runner."""


class EngineWarning(UserWarning):
    """What the engine tells without stopping (a result file repaired on resume, a study part
    skipped): a Python warning for API users, one ``warning:`` line on the command line."""


def swallowed_interrupts(hook, on_interrupt):
    """A ``sys.unraisablehook`` around ``hook`` for Ctrl-C: a KeyboardInterrupt that lands in a
    callback that cannot raise (a weakref's, a ``__del__``) is not printed as "Exception
    ignored"; ``on_interrupt()`` is called instead, so that the command can stop at its next
    check (the CLI's set-up, the runner's next chunk). Everything else goes to ``hook``."""
    def quiet(arg):
        if arg.exc_type is KeyboardInterrupt:
            on_interrupt()
            return
        hook(arg)
    return quiet


_PENDING = []       # a Ctrl-C of this process not yet acted on (see note_interrupt)


def note_interrupt() -> None:
    """Remember a Ctrl-C whose KeyboardInterrupt may not arrive where it was raised (a weakref
    callback, a ``__del__`` swallow it as "Exception ignored"): the command's next check
    (:func:`interrupt_pending`; the runner's, as it starts) stops it instead."""
    if not _PENDING:
        _PENDING.append(True)


def interrupt_pending() -> bool:
    """True once :func:`note_interrupt` was called in this process."""
    return bool(_PENDING)
