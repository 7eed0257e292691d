"""Console feedback: one line per finished stage, and progress bars for work over a second."""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")


@dataclass
class Console:
    """Where stage lines and bars go; `quiet` silences both (errors are printed by the CLI)."""
    quiet: bool = False

    def stage_done(self, name: str, summary: str, seconds: float) -> None:
        if not self.quiet:
            print(f"{name:<10} {summary}  ({seconds:.2f} s)", file=sys.stderr, flush=True)

    def info(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    def bar(self, items: Iterable[T], *, desc: str, total: int | None = None, unit: str = "it") -> Iterator[T]:
        """A tqdm bar that only appears when the loop runs longer than a second."""
        if self.quiet:
            return iter(items)
        from tqdm import tqdm
        return iter(tqdm(items, desc=desc, total=total, unit=unit, delay=1.0, leave=False,
                         file=sys.stderr, dynamic_ncols=True))


SILENT = Console(quiet=True)
