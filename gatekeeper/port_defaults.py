"""A printer port's defaults, in one place: the baud rate, the link's timeouts, the simulator's URL.

Read by the daemon's config (config.py), `gatekeeper printer ...`, `gatekeeper simulate` and
the link itself (printer/link.py), so the command line and the daemon wait alike.
May import: nothing (standard library only).
"""

from __future__ import annotations

__all__ = ["BAUD", "COMMAND_TIMEOUT_S", "CONNECT_TIMEOUT_S", "LONG_COMMAND_TIMEOUT_S", "SIM_PORT_PREFIX",
           "DEFAULT_SIM_PORT", "is_sim_port"]

BAUD = 115200  # Marlin's and Prusa's default; Klipper's host serial ignores it
COMMAND_TIMEOUT_S = 30.0  # an "ok" may take this long before the link asks the printer where it is
CONNECT_TIMEOUT_S = 10.0  # after the port opens, the board may take this long to boot and answer
LONG_COMMAND_TIMEOUT_S = 1800.0  # heating and homing commands (M109, M190, G28...) may take this long
SIM_PORT_PREFIX = "sim://"  # pyserial URL of the in-process simulated printer (printer/protocol_sim.py)
DEFAULT_SIM_PORT = SIM_PORT_PREFIX + "gatekeeper"  # what a bare "sim://" names


def is_sim_port(port: str | None) -> bool:
    """True for a ``sim://NAME`` URL (the simulated printer), False for a device or another URL."""
    return bool(port) and port.startswith(SIM_PORT_PREFIX)
