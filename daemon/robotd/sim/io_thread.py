"""The I/O thread's half of ``SimBase``: calls run on the thread (every fd operation happens
there, so an fd is never closed under a ``select`` and then reused), its wake-up pipe, and a
failure that ends it (kept, handed to every caller)."""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")
log = logging.getLogger("robotd.sim.pty_base")


class IoThread:
    """Mixed into ``SimBase``, which provides ``_serve`` (the loop) and ``_do_unplug``."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], list[Any], threading.Event]] = (
            queue.SimpleQueue()
        )
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.failure: BaseException | None = None  # what ended the I/O thread, if anything

    def _serve(self) -> None:
        raise NotImplementedError

    def _do_unplug(self) -> None:
        raise NotImplementedError

    def _on_io(self, fn: Callable[[], T]) -> T:
        """Run `fn` on the I/O thread (fd safety), or here if there is none."""
        thread = self._thread
        if self.failure is not None:
            raise RuntimeError(f"the simulated base failed: {self.failure!r}") from self.failure
        if thread is None or threading.current_thread() is thread:
            return fn()
        done = threading.Event()
        result: list[Any] = []
        self._calls.put((fn, result, done))
        self._wake()
        if not done.wait(timeout=5):
            raise RuntimeError("sim I/O thread did not respond")
        if result and isinstance(result[0], BaseException):
            raise result[0]
        return result[0] if result else None  # type: ignore[return-value]

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"!")

    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as exc:  # a bug or a bad setting: the base must not go mute
            log.exception("simulated base failed; unplugging it (clients see the port close)")
            with contextlib.suppress(Exception):
                self._do_unplug()
            self.failure = exc  # once unplugged: who sees it sees the port closed too
            self._fail_calls(exc)

    def _fail_calls(self, exc: BaseException) -> None:
        """After the thread failed: every call waiting, and every later one, gets `exc`."""
        while True:
            try:
                _fn, result, done = self._calls.get_nowait()
            except queue.Empty:
                return
            result.append(exc)
            done.set()

    def _run_calls(self) -> None:
        while True:
            try:
                fn, result, done = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                result.append(fn())
            except BaseException as e:  # handed back to the caller's thread
                result.append(e)
            finally:
                done.set()
