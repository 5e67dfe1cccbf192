"""Open a CAN bus from a spec string: the one place where the rig chooses its transport.

Specs::

    socketcan:IFACE      Linux SocketCAN (the real target: socketcan:vcan0, socketcan:can0)
    embedded:NAME        the embedded inter-process bus (dbc.embedded), no kernel CAN needed
    virtual:NAME         python-can's in-process virtual bus (one process only)
    lockstep             reserved: the lockstep runner builds its own simulated bus
    auto                 socketcan:vcan0 if this kernel has AF_CAN and vcan0 is up,
                         else embedded:ddev0 (resolve_spec says which and why)
    INTERFACE:CHANNEL    any other installed python-can interface (pcan:PCAN_USBBUS1,
                         kvaser:0, socketcand:..., gs_usb:..., ...)

Every bus is opened with `ignore_config=True`, so ~/can.conf and the CAN_* environment
variables never change what the rig talks to. Problems raise `BusError` with one line that
says what is wrong and how to fix it.
"""

from __future__ import annotations

import errno
import socket
from pathlib import Path
from typing import Any, Final

import can

from dbc.errors import BusError

AUTO_SOCKETCAN: Final = "socketcan:vcan0"
AUTO_EMBEDDED: Final = "embedded:ddev0"
LOCKSTEP: Final = "lockstep"

#: Where Linux lists network interfaces (a module attribute so tests can point it elsewhere).
SYS_CLASS_NET = Path("/sys/class/net")
_IFF_UP: Final = 0x1

_VCAN_FIX: Final = (
    "fix: sudo modprobe vcan; sudo ip link add dev {iface} type vcan; "
    "sudo ip link set dev {iface} mtu 72; sudo ip link set up {iface} "
    "(or: sudo ddev-hil vcan up) -- or use --bus embedded:NAME"
)


def af_can_error() -> str | None:
    """Why this machine cannot open CAN_RAW sockets, or None if it can."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return "this Python/OS has no AF_CAN (SocketCAN is Linux only)"
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        name = errno.errorcode.get(exc.errno or 0, "?")
        if exc.errno == errno.EAFNOSUPPORT:
            return f"no AF_CAN in this kernel (errno {exc.errno} {name})"
        return f"cannot open a CAN_RAW socket (errno {exc.errno} {name}: {exc.strerror})"
    sock.close()
    return None


def interface_error(iface: str) -> str | None:
    """Why network interface `iface` cannot carry CAN traffic now, or None if it can."""
    path = SYS_CLASS_NET / iface
    if not path.exists():
        return f"no interface {iface}"
    try:
        flags = int((path / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return None  # cannot tell; let python-can try
    if not flags & _IFF_UP:
        return f"interface {iface} is down"
    return None


def socketcan_error(iface: str) -> str | None:
    """Why socketcan:IFACE cannot be opened here, or None."""
    return af_can_error() or interface_error(iface)


def resolve_spec(spec: str) -> tuple[str, str]:
    """The spec that `open_bus(spec)` will open and a short reason for the choice.

    Only "auto" involves a choice; other specs come back unchanged (after validation).
    """
    text = spec.strip() if isinstance(spec, str) else spec
    if text != "auto":
        split_spec(text)  # validates
        return text, "given explicitly"
    why_not = socketcan_error("vcan0")
    if why_not is None:
        return AUTO_SOCKETCAN, "this kernel has AF_CAN and vcan0 is up"
    return AUTO_EMBEDDED, f"{why_not}, so the embedded inter-process bus"


def split_spec(spec: object) -> tuple[str, str]:
    """`"kind:channel"` -> (kind, channel), with one-line errors for malformed specs."""
    if not isinstance(spec, str) or not spec.strip():
        raise BusError(f"bus spec {spec!r} is empty; use e.g. embedded:ddev0 or socketcan:vcan0")
    text = spec.strip()
    if text == LOCKSTEP:
        return LOCKSTEP, ""
    if text == "auto":
        return "auto", ""
    kind, sep, channel = text.partition(":")
    if not sep:
        raise BusError(
            f"bus spec {text!r} has no ':'; use INTERFACE:CHANNEL (embedded:ddev0, "
            "socketcan:vcan0, virtual:NAME), 'auto' or 'lockstep'"
        )
    if not kind or not channel:
        raise BusError(f"bus spec {text!r} needs both an interface and a channel, e.g. "
                       "embedded:ddev0")
    if kind == LOCKSTEP:
        raise BusError(f"bus spec {text!r}: 'lockstep' takes no channel")
    return kind, channel


def open_bus(
    spec: str, *, receive_own_messages: bool = False, fd: bool = True, **kw: Any
) -> can.BusABC:
    """Open the bus named by `spec` (see the module docstring for the forms).

    `fd` enables CAN FD where the interface supports it; extra keywords go to the
    python-can interface. The caller owns the bus and must `shutdown()` it.
    """
    resolved, _ = resolve_spec(spec)
    kind, channel = split_spec(resolved)
    if kind == LOCKSTEP:
        raise BusError(
            "bus spec 'lockstep' is not opened by open_bus: the lockstep runner creates its "
            "own simulated bus in virtual time; run the lockstep runner, or choose "
            "embedded:NAME, socketcan:IFACE or virtual:NAME for a real-time run"
        )
    if kind == "socketcan":
        why_not = socketcan_error(channel)
        if why_not is not None:
            raise BusError(f"cannot open socketcan:{channel}: {why_not}; "
                           + _VCAN_FIX.format(iface=channel))
    if kind not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise BusError(f"bus spec {resolved!r}: unknown python-can interface {kind!r}; "
                       f"installed: {known}")
    config: dict[str, Any] = {"receive_own_messages": receive_own_messages, **kw}
    if kind == "virtual":
        # VirtualBus takes the protocol instead of an fd flag.
        config["protocol"] = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
    else:
        config["fd"] = fd
    try:
        return can.Bus(interface=kind, channel=channel, ignore_config=True, **config)
    except BusError:
        raise
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise BusError(f"cannot open bus {resolved!r}: {detail}") from exc
