"""Emulated lab devices: the Elisa-3 base station and a NatNet server in front of simulated robots.

They run the lab driver's real code paths (packet encoding, USB read/write, NatNet over UDP, the
transfer thread, the watchdog) without hardware. :func:`emulated_lab` wires a complete
:class:`~hiercon_mj.drivers.lab.LabDriver` over both emulators and a real-time simulated team.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence

from hiercon_mj.drivers.base import Driver
from hiercon_mj.drivers.emulators.base_station import EmulatedBaseStation
from hiercon_mj.drivers.emulators.natnet_server import NatNetEmulator
from hiercon_mj.drivers.emulators.plant import RealTimePlant, VirtualClock
from hiercon_mj.drivers.lab import LabConfig, LabDriver, LabRobotConfig

__all__ = [
    "EmulatedBaseStation",
    "EmulatedLab",
    "NatNetEmulator",
    "RealTimePlant",
    "VirtualClock",
    "emulated_lab",
]


@dataclasses.dataclass
class EmulatedLab:
    """A lab driver and the emulators behind it (closing the driver closes the emulators)."""

    driver: LabDriver
    plant: RealTimePlant
    base_station: EmulatedBaseStation
    natnet: NatNetEmulator


def emulated_lab(
    sim_driver: Driver,
    *,
    workspace: object | None = None,
    config: LabConfig | None = None,
    natnet_version: tuple[int, int] = (4, 1),
    mocap_period: float = 0.01,
    real_time_factor: float = 1.0,
    battery_adc: Mapping[str, int] | None = None,
    robot_names: Sequence[str] | None = None,
    lockstep: bool = False,
) -> EmulatedLab:
    """A :class:`LabDriver` talking to an emulated base station and a loopback NatNet server that both
    front ``sim_driver`` (e.g. a :class:`~hiercon_mj.drivers.mujoco.MujocoDriver`) stepped in real time.

    ``config``: lab settings; its robots default to addresses 3001, 3002, ... and rigid bodies 1, 2, ...
    in ``sim_driver.robot_names`` order, and its mocap section is pointed at the emulator.

    ``lockstep=False``: everything runs in threads on the wall clock, as in the lab (the transfer thread,
    the mocap receive thread, the watchdog; the simulation follows the wall clock). ``lockstep=True``: one
    :class:`VirtualClock`, the driver steps radio exchanges, frames and the simulation itself — the same
    packets and datagrams, deterministic and faster than real time (a stalled loop cannot be emulated).
    """
    names = tuple(robot_names) if robot_names is not None else tuple(sim_driver.robot_names)
    cfg = config if config is not None else LabConfig()
    if not cfg.robots:
        robots = tuple(LabRobotConfig(n, 3001 + i, 1 + i) for i, n in enumerate(names))
        cfg = dataclasses.replace(cfg, robots=robots)
    clock = VirtualClock() if lockstep else time.monotonic
    plant = RealTimePlant(sim_driver, real_time_factor=real_time_factor, clock=clock)
    station = EmulatedBaseStation(plant, {r.address: r.name for r in cfg.robots}, battery_adc=battery_adc)
    natnet = NatNetEmulator(
        plant,
        {r.name: (r.rigid_body or 100 + i, r.rigid_body_name or r.name) for i, r in enumerate(cfg.robots)},
        transform=cfg.mocap.transform,
        version=natnet_version, period=mocap_period, clock=clock,
    )  # fmt: skip
    mocap = dataclasses.replace(
        cfg.mocap, backend="natnet", server_address="127.0.0.1", local_address="127.0.0.1", multicast=False,
        command_port=natnet.port, data_port=0,
    )  # fmt: skip
    cfg = dataclasses.replace(cfg, mocap=mocap)
    stepper = None
    if lockstep:
        assert isinstance(clock, VirtualClock)

        def stepper(t: float) -> None:
            clock.advance_to(t)
            plant.advance()
            natnet.step()
    else:
        plant.start()
        natnet.start()
    try:
        driver = LabDriver(
            cfg, names, transport=station, workspace=workspace, place_robots=plant.reset, clock=clock,
            stepper=stepper,
        )  # fmt: skip
    except Exception:
        natnet.close()
        plant.close()
        raise

    def _close() -> None:
        natnet.close()
        plant.close()

    driver.add_close_callback(_close)
    return EmulatedLab(driver, plant, station, natnet)
