"""open_bus / resolve_spec: spec forms, one-line errors that say how to fix, no config leaks."""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

import can
import pytest
import test_embedded_fixtures

from dbc import buses
from dbc.buses import open_bus, resolve_spec, split_spec
from dbc.embedded.bus import EmbeddedBus
from dbc.errors import BusError, HilError

#: shared fixture (tests/test_embedded_fixtures.py), made visible to pytest here
bus_dir = test_embedded_fixtures.bus_dir


@pytest.fixture
def no_af_can(monkeypatch: pytest.MonkeyPatch) -> None:
    """A kernel without CAN: socket(AF_CAN, ...) fails with EAFNOSUPPORT (errno 97)."""
    real = socket.socket

    def fake(family: int = -1, *args: object, **kw: object) -> socket.socket:
        if family == getattr(socket, "AF_CAN", object()):
            raise OSError(errno.EAFNOSUPPORT, os.strerror(errno.EAFNOSUPPORT))
        return real(family, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(socket, "AF_CAN", getattr(socket, "AF_CAN", 29), raising=False)
    monkeypatch.setattr(socket, "CAN_RAW", getattr(socket, "CAN_RAW", 1), raising=False)
    monkeypatch.setattr(socket, "socket", fake)


@pytest.fixture
def fake_net(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """A /sys/class/net of our own, and a kernel whose AF_CAN works."""
    monkeypatch.setattr(buses, "SYS_CLASS_NET", tmp_path)
    monkeypatch.setattr(buses, "af_can_error", lambda: None)
    return tmp_path


def add_iface(net: Path, name: str, up: bool) -> None:
    (net / name).mkdir()
    (net / name / "flags").write_text("0x41\n" if up else "0x80\n")  # IFF_UP|IFF_RUNNING


def one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(exc.value)
    assert "\n" not in text and text
    return text


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("ddev0", "no ':'"),
        (":ddev0", "both an interface and a channel"),
        ("embedded:", "both an interface and a channel"),
        ("lockstep:x", "takes no channel"),
    ],
)
def test_malformed_specs(spec: str, match: str) -> None:
    with pytest.raises(BusError, match=match) as info:
        open_bus(spec)
    one_line(info)


def test_split_spec_forms() -> None:
    assert split_spec("embedded:ddev0") == ("embedded", "ddev0")
    assert split_spec(" socketcan:vcan0 ") == ("socketcan", "vcan0")
    assert split_spec("socketcand:host:29536") == ("socketcand", "host:29536")
    assert split_spec("lockstep") == ("lockstep", "")


def test_lockstep_is_reserved_and_says_why() -> None:
    with pytest.raises(BusError, match="lockstep runner creates its own simulated bus") as info:
        open_bus("lockstep")
    assert "embedded:NAME" in one_line(info)


def test_unknown_interface_lists_the_installed_ones() -> None:
    with pytest.raises(BusError, match="unknown python-can interface 'nosuch'") as info:
        open_bus("nosuch:0")
    text = one_line(info)
    assert "embedded" in text and "socketcan" in text and "virtual" in text


def test_installed_interface_that_cannot_open_becomes_bus_error(monkeypatch) -> None:
    def failing(**kw: object) -> can.BusABC:
        raise can.CanInterfaceNotImplementedError("PCANBasic library\nnot found")

    monkeypatch.setattr(can, "Bus", failing)
    with pytest.raises(BusError, match="cannot open bus 'pcan:PCAN_USBBUS1': PCANBasic") as info:
        open_bus("pcan:PCAN_USBBUS1")
    one_line(info)
    assert isinstance(info.value.__cause__, can.CanInterfaceNotImplementedError)


def test_socketcan_without_af_can_says_why_and_how_to_fix(no_af_can: None) -> None:
    with pytest.raises(BusError) as info:
        open_bus("socketcan:vcan0")
    text = one_line(info)
    assert "no AF_CAN in this kernel (errno 97 EAFNOSUPPORT)" in text
    for fix in ("modprobe vcan", "ip link add dev vcan0 type vcan", "mtu 72",
                "ip link set up vcan0", "--bus embedded:NAME"):
        assert fix in text


def test_socketcan_without_the_interface_says_so(fake_net: Path) -> None:
    with pytest.raises(BusError, match=r"no interface vcan0; fix: .*ip link add dev vcan0") as i:
        open_bus("socketcan:vcan0")
    one_line(i)


def test_socketcan_interface_down_says_so(fake_net: Path) -> None:
    add_iface(fake_net, "vcan1", up=False)
    with pytest.raises(BusError, match=r"interface vcan1 is down; fix: .*ip link set up vcan1"):
        open_bus("socketcan:vcan1")


@pytest.mark.skipif(buses.af_can_error() is None, reason="this kernel has CAN")
def test_socketcan_on_this_machine_fails_with_the_real_reason() -> None:
    with pytest.raises(BusError, match=r"cannot open socketcan:vcan0: .*AF_CAN") as info:
        open_bus("socketcan:vcan0")
    one_line(info)


def test_auto_prefers_vcan0_when_it_is_up(fake_net: Path) -> None:
    add_iface(fake_net, "vcan0", up=True)
    assert resolve_spec("auto") == ("socketcan:vcan0", "this kernel has AF_CAN and vcan0 is up")


def test_auto_falls_back_to_embedded_and_says_why(no_af_can: None) -> None:
    resolved, reason = resolve_spec("auto")
    assert resolved == "embedded:ddev0"
    assert reason.startswith("no AF_CAN in this kernel (errno 97")


def test_auto_without_vcan0(fake_net: Path) -> None:
    assert resolve_spec("auto") == (
        "embedded:ddev0", "no interface vcan0, so the embedded inter-process bus")


def test_explicit_specs_resolve_to_themselves() -> None:
    assert resolve_spec("embedded:x") == ("embedded:x", "given explicitly")
    with pytest.raises(BusError):
        resolve_spec("x")


def test_auto_opens_what_resolve_spec_chose(bus_dir: Path) -> None:
    resolved, _ = resolve_spec("auto")
    with open_bus("auto") as bus:
        kind = resolved.split(":")[0]
        assert type(bus).__module__.split(".")[-1] in {"bus", "socketcan"}
        assert isinstance(bus, EmbeddedBus) == (kind == "embedded")


def test_embedded_spec_opens_fd_bus_by_default(bus_dir: Path) -> None:
    with open_bus("embedded:spec") as a, open_bus("embedded:spec", fd=False) as b:
        assert isinstance(a, EmbeddedBus) and a.protocol == can.CanProtocol.CAN_FD
        assert b.protocol == can.CanProtocol.CAN_20
        a.send(can.Message(arbitration_id=0x10, is_fd=True, data=bytes(32)))
        a.send(can.Message(arbitration_id=0x11, data=b"\x01"))
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x11  # classic bus skips FD frames


def test_embedded_bad_channel_is_a_bus_error(bus_dir: Path) -> None:
    with pytest.raises(BusError, match="bad channel name") as info:
        open_bus("embedded:../x")
    one_line(info)


def test_virtual_spec_with_fd_and_own_messages() -> None:
    with open_bus("virtual:vt", receive_own_messages=True) as a, open_bus("virtual:vt") as b:
        assert a.protocol == can.CanProtocol.CAN_FD
        a.send(can.Message(arbitration_id=0x5, is_fd=True, data=bytes(64)))
        own, other = a.recv(1.0), b.recv(1.0)
        assert own is not None and other is not None and len(other.data) == 64


def test_config_files_and_can_env_never_leak_in(
    bus_dir: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    # Without ignore_config=True, python-can would merge these into the bus arguments and
    # EmbeddedBus would refuse ring_slots=3 (not a power of two).
    conf = tmp_path / "can.conf"
    conf.write_text("[default]\ninterface = virtual\nring_slots = 3\n")
    monkeypatch.setenv("CAN_CONFIG", '{"ring_slots": 3}')
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(BusError):  # the leak would look like this
        can.Bus(interface="embedded", channel="leak")
    with open_bus("embedded:leak") as bus:
        assert isinstance(bus, EmbeddedBus)


def test_bus_error_is_a_hil_error() -> None:
    assert issubclass(BusError, HilError)


@pytest.mark.vcan
@pytest.mark.skipif(buses.socketcan_error("vcan0") is not None,
                    reason=f"no usable vcan0 here: {buses.socketcan_error('vcan0')}")
def test_socketcan_vcan0_round_trip() -> None:
    assert resolve_spec("auto")[0] == "socketcan:vcan0"
    with open_bus("socketcan:vcan0") as a, open_bus("socketcan:vcan0") as b:
        a.send(can.Message(arbitration_id=0x1ABCDE, is_fd=True, data=bytes(range(16))))
        got = b.recv(1.0)
        assert got is not None and bytes(got.data) == bytes(range(16)) and got.is_fd
