"""Two drivers for the core's progress generators (``core.jobs``): a modal one for the UI and a
synchronous one for headless runs.

* :class:`Job` wraps a generator: :meth:`Job.step` advances it for up to a time budget and
  says when it finished (``result`` then holds the returned value); :meth:`Job.cancel`
  closes it, which runs the generator's ``finally`` blocks (they delete partial files).
* :class:`ModalRunner` is the UI side around a Job: a window timer, the window manager's
  progress bar and the status-bar text; :meth:`ModalRunner.finish` removes all three and is
  safe to call more than once (operators call it from ``modal``, ``cancel`` and ``finally``).
* :func:`run_sync` drives a generator to the end in one call (``bpy.app.background``, where
  timers never fire).

:data:`RUNNING` names the jobs currently running modally; operators poll it so a second
bake cannot start while one runs. It lives in memory only, so a crash never leaves a stale
"running" flag in a saved .blend.
"""
from __future__ import annotations

import time

from ..core.jobs import Progress, run

#: Names of the modal jobs running now.
RUNNING: set = set()

#: Seconds of work per timer tick: enough to move on, short enough to keep the UI responsive.
TICK_BUDGET = 0.05


class Job:
    """A progress generator with its state."""

    def __init__(self, gen, name: str):
        self.gen = gen
        self.name = name
        self.progress = Progress(0.0, "starting")
        self.done = False
        self.cancelled = False
        self.result = None

    def step(self, budget: float | None = None) -> bool:
        """Advance for up to ``budget`` seconds (default :data:`TICK_BUDGET`; at least one
        step); True once finished.

        An exception from the job propagates; the generator is finished by then.
        """
        if self.done:
            return True
        budget = TICK_BUDGET if budget is None else budget
        t0 = time.perf_counter()
        try:
            while True:
                self.progress = next(self.gen)
                if time.perf_counter() - t0 >= budget:
                    return False
        except StopIteration as stop:
            self.result = stop.value
            self.done = True
            return True
        except BaseException:
            self.done = True
            raise

    def cancel(self) -> None:
        """Stop the job: its ``finally`` blocks run now (nothing half-written stays)."""
        if not self.done:
            self.cancelled = True
            self.done = True
            self.gen.close()


def run_sync(gen, on_progress=None):
    """Drive ``gen`` to completion and return its result (headless)."""
    return run(gen, on_progress)


class ModalRunner:
    """Timer + progress bar + status text around a :class:`Job` for a modal operator."""

    def __init__(self, context, job: Job, interval: float = 0.01):
        self.job = job
        self.wm = context.window_manager
        self.window = context.window
        self.workspace = context.workspace
        self.timer = self.wm.event_timer_add(interval, window=self.window)
        self.wm.progress_begin(0, 100)
        RUNNING.add(job.name)
        self._status(f"{job.name}: starting (Esc to cancel)")

    def _status(self, text) -> None:
        if self.workspace is not None:
            try:
                self.workspace.status_text_set(text)
            except (AttributeError, ReferenceError):
                pass

    def tick(self) -> bool:
        """One timer tick of work; True when the job finished (exceptions propagate)."""
        done = self.job.step()
        p = self.job.progress
        self.wm.progress_update(int(round(100 * min(max(p.fraction, 0.0), 1.0))))
        self._status(f"{self.job.name}: {p.message} {100 * p.fraction:.0f}% (Esc to cancel)")
        return done

    def cancel(self) -> None:
        self.job.cancel()
        self.finish()

    def finish(self) -> None:
        """Remove the timer, progress bar and status text; idempotent."""
        if self.timer is not None:
            try:
                self.wm.event_timer_remove(self.timer)
            except (ReferenceError, ValueError):
                pass
            self.timer = None
            try:
                self.wm.progress_end()
            except ReferenceError:
                pass
            self._status(None)
        RUNNING.discard(self.job.name)
