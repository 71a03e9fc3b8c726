"""A fake device on the master end of an ``os.openpty`` pair, run in a thread.

The driver under test opens the slave end with pyserial, exactly as it opens ``/dev/ttyUSB0``,
so its own framing, timeouts and error handling run. The fake:

* reads the baud rate the driver set (the pty's termios are shared by both ends) and, when it
  differs from the device's, turns everything it sends into framing garbage and ignores what it
  receives -- what a UART at the wrong baud rate does;
* ``unplug()`` closes the master: the driver's next read fails like a USB unplug (EIO);
  ``plug()`` makes a new pty (the udev name follows it: ``port`` is the new slave path);
* writes without blocking: bytes sent while nobody reads are dropped, as on a real UART.
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import termios
import threading
import time
import tty
from abc import ABC, abstractmethod


class PtyFake(ABC):
    """Base of the serial fakes: pty pair, thread, baud check, unplug/plug."""

    tick_s: float = 0.002

    def __init__(self, *, baud: int, seed: int = 0) -> None:
        self.baud = int(baud)
        self.lock = threading.RLock()
        self.rng = random.Random(seed)
        self.tx_dropped = 0
        self.rx_ignored = 0
        self._master: int | None = None
        self._slave: int | None = None
        self._port: str | None = None
        self._stop = threading.Event()
        self._t_last = time.monotonic()
        self.plug()
        self._thread = threading.Thread(target=self._loop, name=f"{type(self).__name__}", daemon=True)
        self._thread.start()

    # --- link ---------------------------------------------------------------------------------

    @property
    def port(self) -> str | None:
        """The slave path the driver opens (None while unplugged)."""
        return self._port

    def plug(self) -> str:
        """(Re)create the pty; returns the new port path."""
        with self.lock:
            if self._master is not None:
                return self._port or ""
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no CR/LF translation before the driver configures it
            os.set_blocking(master, False)
            self._master, self._slave, self._port = master, slave, os.ttyname(slave)
            self.on_plug()
            return self._port

    def unplug(self) -> None:
        """Close both ends: the driver's next read or write fails like a USB unplug."""
        with self.lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._master = self._slave = self._port = None

    def close(self) -> None:
        """Stop the thread and unplug; idempotent."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self.unplug()

    def baud_matches(self) -> bool:
        """Does the baud rate the driver set on the port equal the device's?"""
        fd = self._master
        if fd is None:
            return False
        want = getattr(termios, f"B{self.baud}", None)
        try:
            speed = termios.tcgetattr(fd)[5]
        except termios.error:
            return True
        return want is None or speed == want

    def send(self, data: bytes) -> None:
        """Write to the host; garbled at a wrong baud rate, dropped when nobody reads."""
        with self.lock:
            fd = self._master
            if fd is None:
                return
            if not self.baud_matches():
                data = bytes(self.rng.randrange(0x80, 0x100) for _ in range(max(1, len(data) // 2)))
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                n = 0
            except OSError:
                return
            self.tx_dropped += len(data) - n

    # --- thread -------------------------------------------------------------------------------

    def _loop(self) -> None:
        while not self._stop.is_set():
            fd = self._master
            if fd is None:
                time.sleep(self.tick_s)
                self._t_last = time.monotonic()
                continue
            try:
                ready, _, _ = select.select([fd], [], [], self.tick_s)
            except (OSError, ValueError):  # closed under us by unplug()
                continue
            data = b""
            if ready:
                try:
                    data = os.read(fd, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:
                    time.sleep(self.tick_s)
                    continue
            now = time.monotonic()
            with self.lock:
                if self._master is None:
                    continue
                if data:
                    if self.baud_matches():
                        self.on_bytes(data)
                    else:
                        self.rx_ignored += len(data)
                        self.on_garbled(data)
                self.on_tick(now, now - self._t_last)
                self._t_last = now

    # --- protocol hooks -----------------------------------------------------------------------

    def on_plug(self) -> None:  # noqa: B027 - optional
        """Called (under the lock) when a new pty is made: power-on behaviour (banners, ...)."""

    def on_garbled(self, data: bytes) -> None:  # noqa: B027 - optional
        """Host bytes received at the wrong baud rate (a device may answer them with an error)."""

    @abstractmethod
    def on_bytes(self, data: bytes) -> None:
        """Bytes from the host (under the lock)."""

    @abstractmethod
    def on_tick(self, now: float, dt: float) -> None:
        """Advance the simulation (under the lock); called every ``tick_s`` at least."""

    def __enter__(self) -> PtyFake:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
