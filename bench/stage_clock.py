"""Time spent in chosen methods of a class or module, for the benchmarks' stage tables."""

import time


class StageClock:
    """Seconds and calls of some methods of ``owner`` (a class or a module), while installed.

    Parameters
    ----------
    owner : class or module
        Whose attributes ``names`` are wrapped while the clock is installed (``with``).
    names : sequence of str
        The methods or functions to time.
    clock : callable, optional
        The clock read around each call, seconds: ``time.perf_counter`` (wall, default) or
        ``time.process_time`` (CPU of this process, all threads: on a shared machine a
        stage's wall time measures the other jobs too).
    """

    def __init__(self, owner, names, clock=time.perf_counter):
        self.owner, self.names, self.clock = owner, names, clock
        self.seconds = dict.fromkeys(names, 0.0)
        self.calls = dict.fromkeys(names, 0)
        self._originals = {}

    def __enter__(self):
        for name in self.names:
            original = getattr(self.owner, name)
            self._originals[name] = original

            def timed(*args, _original=original, _name=name, **kwargs):
                t0 = self.clock()
                try:
                    return _original(*args, **kwargs)
                finally:
                    self.seconds[_name] += self.clock() - t0
                    self.calls[_name] += 1
            setattr(self.owner, name, timed)
        return self

    def __exit__(self, *exc):
        for name, original in self._originals.items():
            setattr(self.owner, name, original)
