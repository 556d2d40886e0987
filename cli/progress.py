"""Progress of the long CLI commands: done/total, rate and time left (ETA).

One reporter for `collect`, `train-model`, `plan-eval`, `finetune`, `transfer` and
`transfer-compare`, fed by the callbacks their stages already have. On a terminal it is a
rich bar on stderr (what the command's own lines said, as its status; the command's event
lines print above it). Elsewhere -- stderr not a terminal (a log file, a pipe, a background
run) or `CI` set -- it prints plain lines, never a carriage-return bar, and only now and
then (the first update, then every `interval` seconds or `percent` % of the work, and the
end), so logs of long runs stay readable and small. `MBRL_PROGRESS=bar|plain` forces a mode;
`MBRL_PROGRESS_SECONDS` sets the plain lines' interval (default 60 s).

The time left is the work left at the rate so far: (total - done) / ((done - start) /
elapsed), where `start` is where this process began (a `--resume` starts from the resumed
count, so work done by an earlier process does not inflate the rate).
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Callable, Mapping, Optional, TextIO

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

BAR, PLAIN = "bar", "plain"
DEFAULT_INTERVAL = 60.0  # seconds between plain lines (at most; `percent` steps print sooner)
DEFAULT_PERCENT = 10.0


def _truthy(value: Optional[str]) -> bool:
    return value is not None and value.strip().lower() not in ("", "0", "false", "no", "off")


def choose_mode(stream: Optional[TextIO] = None, env: Optional[Mapping[str, str]] = None) -> str:
    """BAR or PLAIN for a reporter writing to `stream` (default stderr).

    PLAIN when `CI` is set, `TERM` is dumb or the stream is not a terminal; `MBRL_PROGRESS`
    (bar or plain) overrides all of them."""
    env = os.environ if env is None else env
    forced = (env.get("MBRL_PROGRESS") or "").strip().lower()
    if forced in (BAR, PLAIN):
        return forced
    if _truthy(env.get("CI")) or env.get("TERM") == "dumb":
        return PLAIN
    stream = sys.stderr if stream is None else stream
    try:
        return BAR if stream.isatty() else PLAIN
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return PLAIN


def plain_interval(env: Optional[Mapping[str, str]] = None) -> float:
    """Seconds between plain lines: `MBRL_PROGRESS_SECONDS`, else DEFAULT_INTERVAL."""
    env = os.environ if env is None else env
    try:
        value = float(env.get("MBRL_PROGRESS_SECONDS", DEFAULT_INTERVAL))
    except ValueError:
        return DEFAULT_INTERVAL
    return value if math.isfinite(value) and value >= 0 else DEFAULT_INTERVAL


def rate_so_far(done: float, start: float, elapsed: float) -> Optional[float]:
    """Units per second since this process started at `start` units; None before any work."""
    if elapsed <= 0 or done <= start:
        return None
    return (done - start) / elapsed


def time_left(done: float, total: float, rate: Optional[float]) -> Optional[float]:
    """Seconds to reach `total` at `rate` units per second (0 when done; None without a rate)."""
    if done >= total:
        return 0.0
    if rate is None or not math.isfinite(rate) or rate <= 0:
        return None
    return (total - done) / rate


def format_duration(seconds: Optional[float]) -> str:
    """42s, 3m05s, 2h07m, 1d04h; '?' when unknown."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    s = int(round(max(seconds, 0.0)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def _count(x: float) -> str:
    return f"{x:,.0f}" if float(x).is_integer() else f"{x:,.1f}"


def _rate(rate: Optional[float], unit: str) -> str:
    if rate is None:
        return f"? {unit}/s"
    return f"{rate:,.0f} {unit}/s" if rate >= 100 else f"{rate:.3g} {unit}/s"


class Reporter:
    """Progress toward `total` units, shown as a bar (terminal) or as throttled plain lines.

    `start`: units done before this process began (a --resume's); None: taken from the first
    update, whose time also starts the rate's clock (setup time before the first unit then does
    not count). Use as a context manager; `update` after each unit of work, `note` for a line
    always shown (evaluations, finished rows)."""

    def __init__(
        self,
        title: str,
        total: float,
        unit: str = "steps",
        *,
        start: Optional[float] = None,
        mode: Optional[str] = None,
        interval: Optional[float] = None,
        percent: float = DEFAULT_PERCENT,
        console: Optional[Console] = None,
        clock: Callable[[], float] = time.monotonic,
        write: Optional[Callable[[str], None]] = None,
    ):
        self.title, self.total, self.unit = title, float(total), unit
        self.mode = mode or choose_mode()
        self.interval = plain_interval() if interval is None else interval
        self.percent = percent
        self.clock = clock
        if console is None:
            from .common import console
        self.console = console
        self._write = write or self._stderr
        self.start = start
        self._t0: Optional[float] = clock() if start is not None else None
        self.done = float(start) if start is not None else 0.0
        self.status = ""
        self._rate: Optional[float] = None  # a rate given by the caller (a stage's own measure)
        self._last_line_t: Optional[float] = None
        self._last_line_step = -1  # the `percent` step of the last plain line
        self._pending: Optional[str] = None  # the latest update's plain line, if not printed
        self._bar: Optional[Progress] = None
        self._handle = None

    @staticmethod
    def _stderr(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    # -- numbers ------------------------------------------------------------------------
    def elapsed(self) -> float:
        return 0.0 if self._t0 is None else max(self.clock() - self._t0, 0.0)

    def rate(self) -> Optional[float]:
        """Units per second: the caller's measure if it gave one, else since `start`."""
        if self._rate is not None:
            return self._rate
        return rate_so_far(self.done, self.start or 0.0, self.elapsed())

    def eta(self) -> Optional[float]:
        return time_left(self.done, self.total, self.rate())

    def fraction(self) -> float:
        return 1.0 if self.total <= 0 else min(max(self.done / self.total, 0.0), 1.0)

    def summary(self) -> str:
        """'400/1,000 steps (40%), 12.5 steps/s, ETA 48s'."""
        return (
            f"{_count(self.done)}/{_count(self.total)} {self.unit} ({self.fraction():.0%}), "
            f"{_rate(self.rate(), self.unit)}, ETA {format_duration(self.eta())}"
        )

    def extend(self, units: float) -> None:
        """Add `units` to the total (work whose size is known only once the stage has begun)."""
        self.total += float(units)
        if self._bar is not None:
            self._bar.update(self._handle, total=self.total)

    # -- display ------------------------------------------------------------------------
    def __enter__(self) -> "Reporter":
        if self.mode == BAR:
            self._bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn("{task.fields[counts]}"),
                TextColumn("{task.fields[rate]}"),
                TextColumn("ETA {task.fields[eta]}"),
                TimeElapsedColumn(),
                TextColumn("{task.fields[status]}"),
                console=self.console,
                transient=False,
            )
            self._bar.__enter__()
            self._handle = self._bar.add_task(
                self.title, total=self.total, completed=self.done, **self._fields()
            )
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._bar is not None:
            self._bar.__exit__(exc_type, exc, tb)
            self._bar = None
        elif exc_type is None and self._pending is not None:
            self._write(self._pending)  # the end is always in the log
            self._pending = None
        return False

    def _fields(self) -> dict:
        return {
            "counts": f"{_count(self.done)}/{_count(self.total)} {self.unit}",
            "rate": _rate(self.rate(), self.unit),
            "eta": format_duration(self.eta()),
            "status": self.status,
        }

    def update(
        self,
        done: float,
        status: str = "",
        *,
        rate: Optional[float] = None,
        line: Optional[str] = None,
        always: bool = False,
        hold: bool = False,
    ) -> None:
        """`done` units so far (in all, a resume's included). `status`: the command's figures,
        shown beside the bar; `rate`: the stage's own measure of units per second, if it has
        one; `line`: the plain line's text (default: title and status), to which the summary
        is appended; `always`: show this line whatever the throttle (a finished row), above
        the bar on a terminal; `hold`: do not show this one now (a line with the same figures
        follows), only at the end if nothing else does."""
        now = self.clock()
        if self.start is None:  # the first update starts the clock: the rate counts from here
            self.start, self._t0 = float(done), now
        self.done, self.status, self._rate = float(done), status, rate
        text = line if line is not None else f"{self.title}" + (f": {status}" if status else "")
        if self._bar is not None:
            if always:
                self.note(text)
            self._bar.update(self._handle, completed=self.done, **self._fields())
            return
        text = f"{text}  [{self.summary()}]"
        step = self._step()
        if hold and not always:
            self._pending = text
        elif (
            always
            or self._last_line_t is None
            or now - self._last_line_t >= self.interval
            or step > self._last_line_step
        ):
            self._write(text)
            self._last_line_t, self._last_line_step, self._pending = now, step, None
        else:
            self._pending = text

    def _step(self) -> int:
        """Which `percent` step the work is in (a plain line is due when it moves on)."""
        return int(self.fraction() * 100 // self.percent) if self.percent > 0 else 0

    def note(self, text: str) -> None:
        """A line shown in both modes as it is (above the bar on a terminal): evaluations, faults."""
        if self._bar is not None:
            self.console.print(text, highlight=False, markup=False, soft_wrap=True)
        else:
            self._write(text)


def training_callback(
    reporter: Reporter, train_key: str, val_key: str, digits: int = 4, eval_every: int = 0
) -> Callable[[str, dict], None]:
    """The training loop's callback (`step` and `eval` records) driving `reporter` in steps.

    The status holds the latest training loss and the latest validation loss (said to come at
    the first evaluation before there is one, never shown as nan); in plain lines each
    evaluation is shown as `step N: train_loss X  validation_loss Y` with the time left (the
    step record of an evaluation's step, every `eval_every` and the last, is not shown apart)."""
    last: dict = {}

    def callback(kind: str, record: dict) -> None:
        if kind == "eval":
            last.update(record)
        shown = f"{last[val_key]:.{digits}f}" if val_key in last else "(at the first evaluation)"
        status = f"{train_key} {record[train_key]:.{digits}f}  {val_key} {shown}"
        if kind == "eval":
            reporter.update(
                record["step"],
                status,
                always=reporter.mode == PLAIN,
                line=f"step {record['step']}: {status}",
            )
        else:
            step = record["step"]
            evaluates = step >= reporter.total or (eval_every > 0 and step % eval_every == 0)
            reporter.update(step, status, line=f"step {step}: {status}", hold=evaluates)

    return callback
