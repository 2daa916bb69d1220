"""Progress lines of the long host loops (chunked evaluation), for the command line.

The library stays silent: ``start`` returns a no-op unless a sink is installed with
``reporting(sink)`` (the ``ccjax`` CLI installs one writing ``ccjax SUBCOMMAND: ...``
lines to stderr, unless ``--quiet``). A line is printed at most every ``every`` seconds,
with the rate measured after the first chunk (which includes JAX compilation) and an ETA.
"""

import contextlib
import time

_sink = None  # callable(str) or None (silent)
_every = 2.0  # seconds between lines


@contextlib.contextmanager
def reporting(sink, every: float = 2.0):
    """Send progress lines to ``sink(line)`` inside the block (None: silent)."""
    global _sink, _every
    old = _sink, _every
    _sink, _every = sink, every
    try:
        yield
    finally:
        _sink, _every = old


def say(line: str) -> None:
    """One line to the installed sink (nothing without one)."""
    if _sink is not None:
        _sink(line)


class _Silent:
    def update(self, done):
        pass

    def close(self):
        pass


class _Progress:
    def __init__(self, what, total, unit):
        self.what, self.total, self.unit = what, total, unit
        self.t0 = time.perf_counter()
        self.first = None  # (time, done) after the first chunk
        self.last_line = self.t0
        self.printed = False

    def update(self, done):
        now = time.perf_counter()
        if self.first is None:
            self.first = (now, done)
        if now - self.last_line < _every or done >= self.total:
            return
        self.last_line = now
        self.printed = True
        t1, d1 = self.first
        line = f"{self.what} {done} / {self.total} {self.unit} ({100 * done / self.total:.0f} %)"
        if done > d1 and now > t1:
            rate = (done - d1) / (now - t1)
            line += f", {_count(rate)} {self.unit}/s, ETA {(self.total - done) / rate:.0f} s"
        say(line)

    def close(self):
        if self.printed:  # a long loop: say how long it took
            dt = time.perf_counter() - self.t0
            say(f"{self.what} {self.total} {self.unit} in {dt:.1f} s")


def start(what: str, total: int, unit: str = "points"):
    """A progress report of a loop over ``total`` items: ``.update(done)`` after each chunk,
    ``.close()`` at the end. Silent without a sink (``reporting``)."""
    if _sink is None or total <= 0:
        return _Silent()
    return _Progress(what, int(total), unit)


def _count(x: float) -> str:
    if x >= 1e6:
        return f"{x / 1e6:.1f}M"
    if x >= 1e3:
        return f"{x / 1e3:.1f}k"
    return f"{x:.0f}"
