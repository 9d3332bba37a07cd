"""A small progress bar on stderr for anything that takes seconds; stdout stays clean for --json."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import TextIO, TypeVar

T = TypeVar("T")


class Progress:
    """``with Progress(total, "collect") as bar: ... bar.update(1, loss=0.1)``.

    Redraws at most ten times a second; on a non-terminal stream it writes a
    plain line at most every five seconds plus a final one, so CI logs stay short.
    ``enabled=False`` silences it (``--quiet``).
    """

    def __init__(
        self,
        total: int | None,
        label: str,
        *,
        stream: TextIO | None = None,
        enabled: bool = True,
        unit: str = "it",
    ) -> None:
        self.total = total
        self.label = label
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.count = 0
        self.fields: dict[str, object] = {}
        self._start = time.monotonic()
        self._last_draw = 0.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def update(self, n: int = 1, **fields: object) -> None:
        """Advance by ``n`` and set the trailing ``key=value`` fields."""
        self.count += n
        self.fields.update(fields)
        now = time.monotonic()
        interval = 0.1 if self._tty else 5.0
        if now - self._last_draw >= interval:
            self._draw(final=False)
            self._last_draw = now

    def close(self) -> None:
        """Draw the final state and end the line."""
        self._draw(final=True)

    def _draw(self, final: bool) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self._start
        rate = self.count / elapsed if elapsed > 0 else 0.0
        if self.total:
            frac = min(1.0, self.count / self.total)
            filled = int(24 * frac)
            bar = "#" * filled + "-" * (24 - filled)
            head = f"{self.label} [{bar}] {self.count}/{self.total}"
        else:
            head = f"{self.label} {self.count}"
        extra = " ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.fields.items()
        )
        line = f"{head} {rate:.1f} {self.unit}/s {elapsed:.0f}s {extra}".rstrip()
        if self._tty:
            self.stream.write("\r\x1b[K" + line + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def track(items: Iterable[T], total: int | None, label: str, enabled: bool = True) -> Iterator[T]:
    """Iterate over ``items`` with a progress bar."""
    with Progress(total, label, enabled=enabled) as bar:
        for item in items:
            yield item
            bar.update(1)
