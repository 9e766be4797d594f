"""A one-line progress bar on stderr for long runs (``run``, ``check``, SSP runs)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """A one-line progress bar on stderr (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, label: str, total_s: float, stream: TextIO | None = None) -> None:
        self.label = label
        self.total = total_s
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self._last_decile = -1

    def __call__(self, k: int, n: int) -> None:
        frac = k / n
        wall = time.perf_counter() - self.t0
        rt = (frac * self.total) / wall if wall > 0 else 0.0
        if self.tty:
            bar = "#" * int(30 * frac)
            self.stream.write(
                f"\r{self.label:8s} [{bar:<30s}] {100 * frac:5.1f}% "
                f"t={frac * self.total:7.1f}/{self.total:.0f} s  "
                f"{rt:5.1f}x real time"
            )
            if k == n:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(10 * frac)
            if decile != self._last_decile:
                self._last_decile = decile
                print(
                    f"{self.label}: {100 * frac:3.0f}% (t={frac * self.total:.1f} s, "
                    f"{rt:.1f}x real time)",
                    file=self.stream,
                    flush=True,
                )
