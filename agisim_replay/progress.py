"""Progress of a run on a terminal (tqdm, on stderr): stream time done, %, elapsed, ETA, rate.

Shown only when stderr is a terminal. Where the run's length is known (a synthetic motion, a
JSBSim flight, a log's span, ``--duration``) the bar shows % and the ETA; otherwise it counts
stream seconds. A finished run ends at its final time (100 % when it ran to the end); every
end — success, error, Ctrl-C — closes the line first, so a message after it has a line of its
own.
"""

from __future__ import annotations

from typing import IO, Any

from .records import ImuChunk


class Progress:
    """A tqdm bar over stream seconds; ``update`` per chunk, ``finish`` once."""

    def __init__(self, stream: IO[str], total_s: float | None = None) -> None:
        self.stream = stream
        self.total_s = total_s
        self.samples = 0
        self._bar: Any = None
        self._t0: float | None = None
        self._done_s = 0.0

    @classmethod
    def for_terminal(cls, stream: IO[str]) -> Progress | None:
        return cls(stream) if hasattr(stream, "isatty") and stream.isatty() else None

    def start(self) -> None:
        """Show the bar now (before the first chunk: start-up, compilation, a JSBSim trim)."""
        if self._bar is None:
            from tqdm import tqdm

            total = round(self.total_s, 1) if self.total_s else None
            self._bar = tqdm(total=total, unit="s", unit_scale=False, file=self.stream, dynamic_ncols=True,
                             desc="stream time", mininterval=0.2, leave=True,
                             bar_format=("{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                                         "[{elapsed}<{remaining}{postfix}]") if total else
                             "{desc}: {n:.1f} s [{elapsed}{postfix}]")

    def update(self, chunk: ImuChunk) -> None:
        self.start()
        self.samples += len(chunk)
        if self._t0 is None:
            self._t0 = float(chunk.t_s[0] - chunk.dt_s[0])  # the first interval's start
        done = float(chunk.t_s[-1]) - self._t0
        self._bar.set_postfix_str(f"{self.samples:,d} samples", refresh=False)
        self._bar.update(round(done - self._done_s, 6))
        self._done_s = done

    def finish(self) -> None:
        """Close the line (the bar stays at the time the run reached)."""
        if self._bar is not None:
            self._bar.refresh()
            self._bar.close()
            self._bar = None
