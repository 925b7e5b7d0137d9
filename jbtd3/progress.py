"""Progress of a training run on the terminal: a rich bar, plain lines or nothing
(`progress=bar|lines|off|auto`), and the warnings and notes printed while it
runs, routed so that a live bar is never garbled. Host-side (the CLI's output).
"""

from __future__ import annotations

import sys
import time


def clock(seconds: float) -> str:
    seconds = max(0, round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Reporter:
    """Per-chunk progress as a rich bar, plain lines or nothing (`progress=`), and
    the messages printed while training, so that a live bar is never garbled:
    while it is shown, warnings go through its console, above the bar."""

    LINE_EVERY_S = 5.0  # lines mode: at most one line this often (and the last)

    def __init__(self, mode: str, total_steps: int, done_steps: int):
        if mode == "auto":
            isatty = getattr(sys.stdout, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "lines"
        self.mode, self.bar, self.last_line, self.eval = mode, None, 0.0, "eval -"
        self.total, self.t0 = total_steps, time.perf_counter()
        if mode != "bar":
            return
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn
        from rich.text import Text

        class Bar(Progress):  # the bar line, and under it a line of statistics
            stats = ""

            def get_renderables(self):
                yield self.make_tasks_table(self.tasks)
                yield Text(self.stats)

        # progress=bar draws even into a file or a pipe; auto only on a terminal.
        # Redrawn once per chunk (and when a message is printed above it).
        self.bar = Bar(BarColumn(bar_width=24), TextColumn("{task.fields[info]}"),
                       console=Console(file=sys.stdout, force_terminal=True),
                       auto_refresh=False)
        self.task = self.bar.add_task("train", total=total_steps, completed=done_steps,
                                      info=f"{done_steps:,}/{total_steps:,} steps")
        self.bar.stats = "eval -  beta -"
        self.bar.start()

    def chunk(self, done_steps: int, rate: float | None, eta_s: float, evaluation,
              beta: float, last: bool) -> None:
        """After every chunk call; `rate`: env steps per second, None while no call of
        this session trained (shown as -); `evaluation`: (step, mean, std) of the
        latest evaluation over the finite seeds, or None (lines are printed only then)."""
        shown = "-" if rate is None else f"{rate:,.0f}"
        if self.bar is not None:
            if evaluation is not None:
                step, mean, std = evaluation
                self.eval = f"eval {mean:.2f} +- {std:.2f} (step {step:,})"
            self.bar.stats = (f"{self.eval}  beta {beta:.3f}  "
                              f"elapsed {clock(time.perf_counter() - self.t0)}")
            self.bar.update(self.task, completed=done_steps,
                            info=f"{done_steps:,}/{self.total:,} steps  {shown} steps/s  "
                                 f"eta {clock(eta_s)}")
            self.bar.refresh()
            return
        now = time.perf_counter()
        if (self.mode != "lines" or evaluation is None or evaluation[0] == 0
                or not (now - self.last_line > self.LINE_EVERY_S or last)):
            return
        self.last_line = now
        step, mean, std = evaluation
        print(f"step {step:>9,}  eval {mean:9.2f} +- {std:7.2f}  beta {beta:.3f}  "
              f"{shown:>9} steps/s  eta {eta_s:6.0f} s", flush=True)

    def warn(self, msg: str) -> None:
        """A warning: on stderr, or above the bar while it is shown."""
        if self.bar is not None:
            self.bar.console.print(msg, markup=False, highlight=False, soft_wrap=True)
        else:
            print(msg, file=sys.stderr, flush=True)

    def note(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.console.print(msg, markup=False, highlight=False, soft_wrap=True)
        else:
            print(msg, flush=True)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None
