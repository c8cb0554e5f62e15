"""How the project's command-line tools end when the reader of their output goes away
(``python -m baselines.evaluate ... | head -3``): quietly, as ``cat`` does, not with a traceback;
and how they read a ``key=value`` argument's value (:func:`literal`).

Every ``python -m`` tool (:mod:`baselines.evaluate`, :mod:`training.compare`,
:mod:`training.curves`, :mod:`training.export`, :mod:`training.train`) runs its ``main`` through
:func:`run_main`; each ``main`` keeps its own Ctrl-C line (exit 130), which names what it kept.
The tools write each file whole (:func:`baselines.output.write_atomic`) and each CSV row flushed,
so one stopped at a ``print`` leaves no file half-written, and what it wrote stays.
"""
from __future__ import annotations

import ast
import os
import select
import sys

#: the exit status when stdout's reader has gone: 128 + SIGPIPE, what a shell reports for a tool
#: that signal ended (1 already means a failure in these tools)
BROKEN_PIPE_EXIT = 141


def literal(text: str):
    """A command-line value: the Python literal ``text`` spells, else ``text`` itself (also
    where parsing it runs out of memory or recursion: a 60,000-character ``---...1``)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text


def run_main(main, argv=None) -> int:
    """``main(argv)``'s exit status, stdout flushed; :data:`BROKEN_PIPE_EXIT`, with nothing on
    stderr, if stdout's reader closed the pipe."""
    try:
        status = main(argv)
        sys.stdout.flush()  # here, not at exit, where the interpreter only reports a failure
        return status
    except BrokenPipeError as err:
        if not reader_gone(err):
            raise
        # the Python docs' recipe: what is still buffered goes nowhere, so the interpreter's own
        # flush at exit cannot fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return BROKEN_PIPE_EXIT


def reader_gone(err: BaseException) -> bool:
    """Whether ``err`` is stdout's broken pipe: a ``BrokenPipeError`` while stdout's pipe has no
    reader (another pipe's, e.g. a worker connection's, is an error to report)."""
    if not isinstance(err, BrokenPipeError):
        return False
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no file descriptor: not a pipe that broke
        return False
    if not hasattr(select, "poll"):  # Windows: no way to ask; as the recipe, take it as gone
        return True
    poll = select.poll()
    poll.register(fd, 0)  # POLLERR and POLLHUP are reported whatever the mask
    return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poll.poll(0))


if __name__ == "__main__":  # a library module: say where the tools are, not exit silently
    sys.exit("baselines.cli holds the command-line tools' shared helpers and is not a tool; the "
             "tools are python -m baselines.evaluate, training.compare, training.curves, "
             "training.export, training.significance and training.train (each with --help)")
