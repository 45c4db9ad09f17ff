"""Console entry points whose stdout reader may go early (``clutch-report BAG | head``)."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any


class _Stdout:
    """A text stream that drops what it is given once its reader has gone (EPIPE): the
    descriptor then points at /dev/null, so the interpreter's last flush is quiet too."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def _drop(self) -> None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, self._stream.fileno())
        finally:
            os.close(devnull)

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._drop()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._drop()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def quiet_on_closed_stdout(main: Callable[..., int]) -> Callable[..., int]:
    """``main`` that goes on with its work when its stdout's reader has gone: the rest of
    the text is dropped (no BrokenPipeError traceback), files, bags and the exit code are as
    without the pipe."""

    @functools.wraps(main)
    def wrapped(*args: Any, **kwargs: Any) -> int:
        original = sys.stdout
        if original is None or isinstance(original, _Stdout):
            return main(*args, **kwargs)
        sys.stdout = _Stdout(original)
        try:
            code = main(*args, **kwargs)
            sys.stdout.flush()
            return code
        finally:
            sys.stdout = original

    return wrapped
