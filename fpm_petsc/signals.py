"""SIGINT and SIGTERM (Ctrl-C, a batch system's end of time) during a run only set a flag: the
run finishes its step, writes a checkpoint and stops cleanly."""
import signal


class SignalFlag:
    """Catches SIGINT and SIGTERM while in a `with` block; `caught` is the last signal's number
    (0 for none). The handlers are put back after."""

    def __init__(self):
        self.caught = 0
        self._previous = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._catch)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _catch(self, number, frame):
        self.caught = int(number)


def signal_name(number):
    return signal.Signals(number).name
