"""Status lines for terminals and log files: a training run's progress every ~30 s.

:class:`ProgressCallback` is an SB3 callback that prints, every ``interval`` seconds of wall
time, one flushed line such as (after the ``[sb3_blocks.train]`` prefix)::

    step 4000/10000 (40%)  52 steps/s  episodes 80  success 0.12 (last 80)  stage 0 (1 block)  ETA 1m55s

Unlike SB3's progress bar (``--progress``) it writes plain lines, which a log file (CI,
``nohup``) keeps.  :class:`Heartbeat` prints a line every ``interval`` seconds from a
background thread while a long call that has no steps to hook into runs (an evaluation).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from typing import Any, Callable, Deque, Optional, TextIO

from stable_baselines3.common.callbacks import BaseCallback

#: Seconds between status lines by default.
DEFAULT_INTERVAL = 30.0


def format_duration(seconds: float) -> str:
    """``3725`` -> ``1h02m05s``, ``115`` -> ``1m55s``, ``7`` -> ``7s``.

    :param seconds: a non-negative duration
    """
    total = int(round(seconds))
    hours, rest = divmod(total, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m{secs:02d}s"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


class ProgressCallback(BaseCallback):
    """Print a status line every ``interval`` seconds of training: env steps done of the
    budget, env steps per second (since the previous line), episodes finished, the training
    success rate over the last ``window`` finished episodes of the current stage, the stage,
    and the time left at the recent rate.

    One instance serves every ``learn`` call of a run (the trainer calls ``learn`` once per
    curriculum stage), so the counts and the clock carry over; the success window restarts
    when the stage label changes.

    :param total_timesteps: the run's budget in env steps (``num_timesteps`` at the end)
    :param interval: seconds of wall time between lines (0: a line at every step)
    :param stage: returns the current stage's label, e.g. ``"0 (1 block, stack False)"``;
        None leaves the stage out
    :param window: finished episodes in the rolling success rate
    :param prefix: the start of every line
    :param file: where lines go (default: ``sys.stdout`` at the time of printing)
    :param verbose: SB3's callback verbosity (unused)
    """

    def __init__(
        self,
        total_timesteps: int,
        interval: float = DEFAULT_INTERVAL,
        stage: Optional[Callable[[], str]] = None,
        window: int = 100,
        prefix: str = "[sb3_blocks.train]",
        file: Optional[TextIO] = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if interval < 0:
            raise ValueError(f"progress interval must be >= 0 seconds, got {interval}")
        if window < 1:
            raise ValueError(f"progress window must be >= 1 episode, got {window}")
        self.total_timesteps = int(total_timesteps)
        self.interval = float(interval)
        self.stage = stage
        self.prefix = prefix
        self.file = file
        self.successes: Deque[float] = deque(maxlen=window)
        self.episodes: Optional[int] = None
        self.lines = 0
        self._stage_label: Optional[str] = None
        self._last_time = 0.0
        self._last_steps = 0

    def _on_training_start(self) -> None:
        if self.episodes is None:  # the run's first learn call (a resumed run's episodes count on)
            self.episodes = int(getattr(self.model, "_episode_num", 0))
        label = self.stage() if self.stage is not None else None
        if label != self._stage_label:
            self.successes.clear()
            self._stage_label = label
        self._last_time = time.monotonic()
        self._last_steps = self.num_timesteps

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is not None and any(dones):
            infos = self.locals.get("infos") or [{}] * len(dones)
            for done, info in zip(dones, infos):
                if done:
                    self.episodes = (self.episodes or 0) + 1
                    if "is_success" in info:
                        self.successes.append(float(info["is_success"]))
        now = time.monotonic()
        if now - self._last_time >= self.interval:
            self.report(now)
        return True

    def status(self, now: float) -> str:
        """The status line at time ``now`` (``time.monotonic()``), without the prefix.

        :param now: the current ``time.monotonic()``
        """
        steps = self.num_timesteps
        elapsed = now - self._last_time
        rate = (steps - self._last_steps) / elapsed if elapsed > 0 else 0.0
        percent = 100.0 * steps / self.total_timesteps if self.total_timesteps else 100.0
        parts = [f"step {steps}/{self.total_timesteps} ({percent:.0f}%)", f"{rate:.0f} steps/s"]
        parts.append(f"episodes {self.episodes or 0}")
        if self.successes:
            parts.append(f"success {sum(self.successes) / len(self.successes):.2f} (last {len(self.successes)})")
        else:
            parts.append("success - (no episode finished in this stage)")
        if self._stage_label is not None:
            parts.append(f"stage {self._stage_label}")
        left = max(0, self.total_timesteps - steps)
        parts.append(f"ETA {format_duration(left / rate)}" if rate > 0 else "ETA -")
        return "  ".join(parts)

    def report(self, now: Optional[float] = None) -> None:
        """Print the status line and restart the rate's window.

        :param now: the current ``time.monotonic()`` (default: read the clock)
        """
        now = time.monotonic() if now is None else now
        print(f"{self.prefix} {self.status(now)}", file=self.file or sys.stdout, flush=True)
        self.lines += 1
        self._last_time = now
        self._last_steps = self.num_timesteps


class Heartbeat:
    """A context manager that prints ``message()`` every ``interval`` seconds from a daemon
    thread until the block ends: for long calls with nothing to hook into.

    :param message: returns the line to print (called from the thread)
    :param interval: seconds between lines; 0 or less prints nothing
    :param file: where lines go (default: ``sys.stdout`` at the time of printing)
    """

    def __init__(self, message: Callable[[], str], interval: float = DEFAULT_INTERVAL, file: Optional[TextIO] = None):
        self.message = message
        self.interval = interval
        self.file = file
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            stream = self.file or sys.stdout
            stream.write(self.message() + "\n")  # one write: no interleaving with the main thread's
            stream.flush()

    def __enter__(self) -> Heartbeat:
        if self.interval > 0:
            self._thread = threading.Thread(target=self._run, name="sb3_blocks-heartbeat", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
