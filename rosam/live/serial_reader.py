"""Reader threads: a serial port (pyserial) or a UDP socket on loopback, chunks to a sink.

pyserial's ``readline()`` applies its timeout per byte and can block for long, so a reader
takes ``read(in_waiting or 1)``: whatever has arrived, or one byte within ``read_timeout_s``;
the parsers keep partial lines across chunks. An unplugged device raises SerialException or
OSError: the port is closed and the same path reopened with exponential backoff until it
comes back (or stop is set); the sink hears ``lost`` and ``reopened`` so the gap is logged and
recorded, and the estimators keep their state across it.
"""
from __future__ import annotations

import socket
import threading
import time
from typing import Protocol

import serial

from rosam.core.errors import RosamError
from rosam.live.clock import now
from rosam.live.config import LiveConfig

SERIAL_ERRORS = (serial.SerialException, OSError)


class Sink(Protocol):
    def chunk(self, port: str, data: bytes) -> None: ...
    def lost(self, port: str, why: str) -> None: ...
    def reopened(self, port: str, gap_s: float) -> None: ...


def open_serial(path: str, baud: int, config: LiveConfig):
    return serial.Serial(path, baud, timeout=config.read_timeout_s)


def check_serial(path: str, baud: int, config: LiveConfig):
    """First open in the caller's thread: a wrong path at start is a user error, not an unplug."""
    try:
        return open_serial(path, baud, config)
    except (serial.SerialException, OSError, ValueError) as e:
        raise RosamError(f"cannot open serial port {path}: {e}") from None


class SerialReader(threading.Thread):
    def __init__(self, port_name: str, path: str, baud: int, sink: Sink, stop: threading.Event,
                 config: LiveConfig, first=None, init_bytes: list[bytes] = ()):
        super().__init__(name=f"rosam-{port_name}-reader", daemon=True)
        self.port_name, self.path, self.baud = port_name, path, baud
        self.sink, self.stop, self.config = sink, stop, config
        self._ser = first
        self.init_bytes = list(init_bytes)
        self.reopens = 0

    def run(self) -> None:
        lost_at = None
        while not self.stop.is_set():
            if self._ser is None:
                self._ser = self._reopen()
                if self._ser is None:
                    return
                self.reopens += 1
                self.sink.reopened(self.port_name, now() - lost_at)
            self._send_init()
            try:
                self._pump(self._ser)
            except SERIAL_ERRORS as e:
                lost_at = now()
                self.sink.lost(self.port_name, f"{self.path}: {e}")
            finally:
                self._close()

    def _pump(self, ser) -> None:
        while not self.stop.is_set():
            data = ser.read(ser.in_waiting or 1)
            if data:
                self.sink.chunk(self.port_name, data)

    def _reopen(self):
        delay = self.config.reconnect_backoff_s
        while not self.stop.wait(delay):
            try:
                return open_serial(self.path, self.baud, self.config)
            except (serial.SerialException, OSError, ValueError):
                delay = min(2 * delay, self.config.reconnect_backoff_max_s)
        return None

    def _send_init(self) -> None:
        # DWM1001 --init: "\r\r" enters the shell, then "lec\r" starts the CSV output.
        for i, b in enumerate(self.init_bytes):
            if i:
                self.stop.wait(self.config.init_delay_s)
            try:
                self._ser.write(b)
            except SERIAL_ERRORS:
                return

    def _close(self) -> None:
        try:
            if self._ser is not None:
                self._ser.close()
        except SERIAL_ERRORS:
            pass
        self._ser = None


class UdpReader(threading.Thread):
    """Odometry as UDP datagrams on 127.0.0.1:PORT; one datagram is one line."""

    def __init__(self, port_name: str, udp_port: int, sink: Sink, stop: threading.Event, config: LiveConfig):
        super().__init__(name=f"rosam-{port_name}-udp", daemon=True)
        self.port_name, self.sink, self.stop = port_name, sink, stop
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", udp_port))
        except OSError as e:
            raise RosamError(f"cannot listen on UDP 127.0.0.1:{udp_port}: {e.strerror}") from None
        self.sock.settimeout(config.read_timeout_s)

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                try:
                    data = self.sock.recv(65536)
                except (socket.timeout, TimeoutError):
                    continue
                except OSError:
                    time.sleep(0.05)
                    continue
                if data:
                    self.sink.chunk(self.port_name, data if data.endswith(b"\n") else data + b"\n")
        finally:
            self.sock.close()
