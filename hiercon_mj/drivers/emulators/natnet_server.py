"""An emulated NatNet server: the simulated robots' poses as real NatNet frames over loopback UDP.

It binds one UDP socket on ``127.0.0.1`` (the command port; port 0 = any free one), answers connect
requests (message 0) with a server-info message (1) announcing its NatNet version and a 10 MHz clock,
and then sends a frame of data (7) every ``period`` seconds to every client that connected or sent a
keep-alive — the unicast mode of Motive. Frames are built with
:func:`~hiercon_mj.drivers.natnet.build_frame`: each robot's pose sample (with its noise, dropout as
"tracking lost", and latency as camera mid-exposure stamp) is mapped back into the mocap frame with the
inverse of the configured :class:`~hiercon_mj.drivers.natnet.MocapTransform`.

Only loopback: clients on other addresses are ignored, and nothing is ever sent elsewhere.

Fault injection: :meth:`NatNetEmulator.pause` / :meth:`resume` (mocap silence), :attr:`hidden` (robots
reported with tracking lost).
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable, Mapping

from hiercon_mj.drivers.emulators.plant import RealTimePlant
from hiercon_mj.drivers.natnet import (
    NAT_CONNECT,
    NAT_KEEPALIVE,
    MocapTransform,
    RigidBody,
    build_frame,
    build_server_info,
)
from hiercon_mj.worker import Worker

__all__ = ["NatNetEmulator"]

LOOPBACK = "127.0.0.1"
CLOCK_HZ = 10_000_000


class NatNetEmulator:
    """Publishes the plant's pose samples as NatNet frames to loopback clients.

    Args:
        plant: the simulated team.
        rigid_bodies: robot name → rigid-body id.
        transform: the workspace ↔ mocap transform the client is configured with.
        version: NatNet version to speak, (major, minor), ≥ (3, 0).
        period: seconds between frames (Motive's frame rate inverse).
        port: command port on 127.0.0.1 (0 = a free port; read :attr:`port` after construction).
        clock: the clock frames are timed and stamped by (wall clock, or the lock-step virtual clock).
    """

    def __init__(
        self,
        plant: RealTimePlant,
        rigid_bodies: Mapping[str, int],
        *,
        transform: MocapTransform | None = None,
        version: tuple[int, int] = (4, 1),
        period: float = 0.01,
        port: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.clock = clock
        self.plant = plant
        self.rigid_bodies = dict(rigid_bodies)
        self.transform = transform if transform is not None else MocapTransform()
        self.version = version
        self.period = float(period)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, port))
        self.port = self.sock.getsockname()[1]
        self.clients: set[tuple[str, int]] = set()
        self.hidden: set[str] = set()
        self.frames_sent = 0
        self._frame = 0
        self._paused = threading.Event()
        self._worker = Worker(self._run, name="natnet-emulator")
        self._running = self._worker.keep_running
        self._clock0 = clock()
        self._next_frame = clock()

    def pause(self) -> None:
        """Stop sending frames (mocap silence) until :meth:`resume`."""
        self._paused.set()

    def resume(self) -> None:
        """Send frames again."""
        self._paused.clear()

    def _ticks(self, t: float) -> int:
        return max(1, int((t - self._clock0) * CLOCK_HZ))

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr[0] != LOOPBACK or len(data) < 4:
            return
        message_id = int.from_bytes(data[:2], "little")
        if message_id == NAT_CONNECT:
            info = build_server_info(
                natnet_version=(self.version[0], self.version[1], 0, 0), clock_frequency=CLOCK_HZ,
                data_port=self.port, multicast=False,
            )  # fmt: skip
            self.sock.sendto(info, addr)
            self.clients.add(addr)
        elif message_id == NAT_KEEPALIVE:
            self.clients.add(addr)

    def frame(self) -> bytes:
        """The frame-of-data message for the plant's current pose samples."""
        obs = self.plant.observation()
        now = self.clock()
        bodies = []
        oldest = obs.t
        for name, rb_id in self.rigid_bodies.items():
            r = obs.robots[name]
            valid = r.pose is not None and name not in self.hidden
            if r.pose is not None:
                pos, quat = self.transform.inverse(r.pose, height=0.015)
                oldest = min(oldest, r.pose_time)
            else:
                pos, quat = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
            bodies.append(RigidBody(rb_id, pos, quat, 0.0002, valid))
        age = max(0.0, (obs.t - oldest) / self.plant.real_time_factor)
        self._frame += 1
        stamps = (self._ticks(now - age), self._ticks(now), self._ticks(now))
        return build_frame(self._frame, bodies, version=self.version, timestamp=obs.t, stamps=stamps)

    def start(self) -> None:
        """Start the server thread (idempotent)."""
        self._worker.start()

    def _publish(self) -> None:
        if self._paused.is_set() or not self.clients:
            return
        msg = self.frame()
        for addr in list(self.clients):
            try:
                self.sock.sendto(msg, addr)
            except OSError:
                self.clients.discard(addr)
        self.frames_sent += 1

    def step(self) -> None:
        """Lock-step: answer pending requests, then publish a frame if one is due at ``clock()``."""
        while True:
            ready, _, _ = select.select([self.sock], [], [], 0.0)
            if not ready:
                break
            data, addr = self.sock.recvfrom(4096)
            self._handle(data, addr)
        if self.clock() + 1e-12 >= self._next_frame:
            self._next_frame += self.period * max(1, int((self.clock() - self._next_frame) / self.period) + 1)
            self._publish()

    def _run(self) -> None:
        next_t = self.clock()
        while self._running.is_set():
            timeout = max(0.0, next_t - self.clock())
            try:
                ready, _, _ = select.select([self.sock], [], [], timeout)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    data, addr = self.sock.recvfrom(4096)
                except OSError:
                    continue
                self._handle(data, addr)
                continue
            next_t += self.period
            if self.clock() - next_t > self.period:
                next_t = self.clock()
            self._publish()

    def close(self) -> None:
        """Stop the thread and close the socket. Idempotent."""
        self._worker.stop(timeout=1.0)
        self.sock.close()
