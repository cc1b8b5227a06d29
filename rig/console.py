"""Shared pieces of the command line's output: the rich consoles and the progress display."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

console = Console()
err_console = Console(stderr=True)


@contextmanager
def progress_callback(description: str) -> Iterator[Callable[[float, str], None]]:
    """A progress bar, handed to library code as ``callback(fraction_done, message)``.

    Library code never draws: it calls the callback; this is the only place that draws.
    """
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f} %"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[message]}"),
        console=err_console,
        transient=False,
    ) as progress:
        task = progress.add_task(description, total=1.0, message="")

        def update(fraction: float, message: str = "") -> None:
            progress.update(task, completed=min(max(fraction, 0.0), 1.0), message=message)

        yield update
