"""Progress, cancel and log for core functions, without QGIS.

Core functions take a ``progress: Progress`` argument (default a silent one),
call ``progress(fraction, message)`` as they go and ``progress.check()``
between steps. The Processing glue adapts QgsProcessingFeedback to this, and a
plain script can pass ``Progress(print_progress)`` or nothing.
"""
from __future__ import annotations


class UserError(Exception):
    """Expected failure caused by the input: the message says what is wrong and
    what to do. Processing shows it as a QgsProcessingException."""


class Cancelled(Exception):
    """Raised by Progress.check() once the user asked to cancel."""


class Progress:
    def __init__(self, on_progress=None, is_cancelled=None, on_log=None,
                 start=0.0, end=1.0):
        self._on_progress = on_progress
        self._is_cancelled = is_cancelled
        self._on_log = on_log
        self._start = start
        self._end = end

    def __call__(self, fraction, message=None):
        """Report ``fraction`` (0..1) of this step done."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        if self._on_progress is not None:
            self._on_progress(self._start + fraction * (self._end - self._start), message)
        self.check()

    def log(self, message):
        if self._on_log is not None:
            self._on_log(message)

    def cancelled(self):
        return bool(self._is_cancelled and self._is_cancelled())

    def check(self):
        if self.cancelled():
            raise Cancelled("cancelled by the user")

    def sub(self, start, end):
        """A Progress for a sub-step covering [start, end] of this one."""
        span = self._end - self._start
        return Progress(self._on_progress, self._is_cancelled, self._on_log,
                        self._start + start * span, self._start + end * span)


SILENT = Progress()
