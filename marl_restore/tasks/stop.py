"""Stop signals (SIGTERM from SLURM / docker stop, SIGINT from Ctrl-C) as one exception, :class:`Stopped`,
which :func:`marl_restore.tasks.run_task` turns into one line naming the signal and exit 128 + it (130
for SIGINT, 143 for SIGTERM). Each task adds what it kept (``note``) before it passes it on."""

from __future__ import annotations

import signal

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Stopped(KeyboardInterrupt):
    """A stop signal; a KeyboardInterrupt, so nothing on the way catches it as an error."""

    def __init__(self, signum: int, note: str = ""):
        super().__init__(signal.Signals(signum).name)
        self.signum, self.note = signum, note

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


class StopRequest:
    """Training's stop: the first signal is a request (the loop ends the episode, writes a checkpoint and
    ends the run interrupted); a second signal stops at once."""

    def __init__(self):
        self.signum = 0
        try:
            for sig in SIGNALS:
                signal.signal(sig, self._handler)
        except ValueError:  # not the main thread
            pass

    @property
    def requested(self) -> bool:
        return bool(self.signum)

    def _handler(self, signum, frame):
        if self.requested:
            raise Stopped(signum)
        self.signum = signum

    def check(self) -> None:
        if self.requested:
            raise Stopped(self.signum)
