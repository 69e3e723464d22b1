"""Progress bars for long work (rich), as the ``progress(message, fraction)`` callables the cores accept."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Callable, Iterator


@contextmanager
def progress_bar(title: str, enabled: bool = True) -> Iterator[Callable[[str, float], None]]:
    """A rich progress bar on stderr (nothing when disabled or stderr is not a terminal)."""
    if not enabled or not sys.stderr.isatty():
        yield lambda _msg, _frac: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.fields[title]}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), TextColumn("{task.description}"), console=Console(stderr=True),
                  transient=True) as prog:
        task = prog.add_task("", total=1.0, title=title)

        def update(msg: str, frac: float) -> None:
            prog.update(task, completed=min(max(frac, 0.0), 1.0), description=msg[:60])

        yield update
