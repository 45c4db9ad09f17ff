"""Progress bars of the long commands (tqdm, on stderr).

A bar shows only when stderr is a terminal (tqdm's ``disable=None``): piped or logged output
(CI, ``clutch-rig`` calling ``clutch-report``, tests) stays free of it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def bar(total: float | None = None, desc: str = "", unit: str = "it", **options):
    """A tqdm bar on stderr, silent when stderr is not a terminal (use as a context manager)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=None, leave=False,
                dynamic_ncols=True, **options)


def track(items: Iterable[T], desc: str = "", unit: str = "it",
          total: float | None = None) -> Iterator[T]:
    """``items`` with a bar (total from ``len(items)`` when it has one)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with bar(total=total, desc=desc, unit=unit) as progress:
        for item in items:
            yield item
            progress.update(1)


def dask_tasks(progress, counts_prefix: str):
    """A dask callback (local schedulers) that advances ``progress`` by ``len(result)`` when a
    task whose key starts with ``counts_prefix`` finishes (a batch of runs)."""
    from dask.callbacks import Callback

    class _Tasks(Callback):
        def _posttask(self, key, result, dsk, state, worker_id) -> None:
            name = key[0] if isinstance(key, tuple) else key
            if isinstance(name, str) and name.startswith(counts_prefix):
                progress.update(len(result))

    return _Tasks()
