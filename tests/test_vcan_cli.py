"""`ddev-hil vcan`: the "cannot" paths on this kernel, and the planning logic with given states.

The "can" path (a kernel with vcan, as root and not) runs inside the microVM:
tests/vcan/test_vcan_updown.py.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from dbc.errors import BusError, ConfigError
from tools.cli import main
from tools.commands import vcan
from tools.commands.vcan import LinkState, apply, check_name, plan_down, plan_up, read_link

ROOT = Path(__file__).resolve().parent.parent
ABSENT = LinkState(name="vcan0", exists=False)
VCAN_UP_FD = LinkState(name="vcan0", exists=True, is_can=True, is_virtual=True, up=True, mtu=72)


def test_no_af_can_is_reported_in_one_line_with_exit_2() -> None:
    problem = vcan.af_can_problem()
    if problem is None:
        pytest.skip("this kernel has AF_CAN: the no-AF_CAN path is checked where it is absent")
    for action in ("up", "down", "status"):
        result = subprocess.run([sys.executable, "-m", "tools.cli", "vcan", action],
                                capture_output=True, text=True, cwd=ROOT, check=False)
        assert result.returncode == 2
        assert result.stdout == ""
        assert result.stderr.splitlines() == [
            "ddev-hil: error: no AF_CAN in this kernel: socket(AF_CAN) fails with errno 97 "
            "(EAFNOSUPPORT); use a Linux kernel with CAN support, the microVM "
            "(ddev-hil microvm run), or --bus embedded:ddev0"]


@pytest.mark.parametrize("command", [["run", "dlc"], ["plant", "--scenario", "dlc"], ["ecu"]])
def test_socketcan_vcan0_without_af_can_fails_in_one_line_naming_why_and_fix(
        command: list[str], tmp_path: Path) -> None:
    """Issue 9: asking the rig's commands for socketcan:vcan0 on a kernel without CAN (this
    machine's and CI's) ends in one `ddev-hil: error:` line with the reason (no AF_CAN,
    errno 97) and the fix, exit 2; `run` leaves no run directory behind."""
    if vcan.af_can_problem() is None:
        pytest.skip("this kernel has AF_CAN: the microVM suite runs the working path")
    out = tmp_path / "run"
    argv = [*command, "--bus", "socketcan:vcan0"]
    if command[0] == "run":
        argv += ["--out", str(out)]
    result = subprocess.run([sys.executable, "-m", "tools.cli", *argv], capture_output=True,
                            text=True, cwd=ROOT, check=False, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("ddev-hil: error: cannot open socketcan:vcan0: ")
    assert "no AF_CAN in this kernel (errno 97 EAFNOSUPPORT)" in line  # why
    for fix in ("modprobe vcan", "ip link add dev vcan0 type vcan", "--bus embedded:NAME"):
        assert fix in line  # how to fix it
    assert not out.exists()


def test_plan_up_from_nothing_loads_module_adds_sets_fd_mtu_and_brings_up() -> None:
    assert plan_up(ABSENT, 72, euid=0, vcan_loaded=False) == [
        ["modprobe", "vcan"],
        ["ip", "link", "add", "dev", "vcan0", "type", "vcan"],
        ["ip", "link", "set", "dev", "vcan0", "mtu", "72"],
        ["ip", "link", "set", "dev", "vcan0", "up"],
    ]
    assert plan_up(ABSENT, 72, euid=0, vcan_loaded=True)[0][:3] == ["ip", "link", "add"]


def test_plan_up_changing_mtu_takes_the_link_down_first() -> None:
    classic = dataclasses.replace(VCAN_UP_FD, mtu=16)
    assert plan_up(classic, 72, euid=0, vcan_loaded=True) == [
        ["ip", "link", "set", "dev", "vcan0", "down"],
        ["ip", "link", "set", "dev", "vcan0", "mtu", "72"],
        ["ip", "link", "set", "dev", "vcan0", "up"],
    ]


def test_plan_up_nothing_to_do_needs_no_root() -> None:
    assert plan_up(VCAN_UP_FD, 72, euid=1000, vcan_loaded=True) == []


@pytest.mark.parametrize(
    ("state", "euid", "needle"),
    [
        (ABSENT, 1000, "creating or changing vcan0 needs root (CAP_NET_ADMIN), this is uid 1000"),
        (LinkState(name="vcan0", exists=True, is_can=False, is_virtual=True, up=True, mtu=1500),
         0, "vcan0 exists and is not a CAN interface (vcan0: up, not CAN, mtu 1500 (?))"),
        (LinkState(name="vcan0", exists=True, is_can=True, is_virtual=False, up=False, mtu=16),
         0, "vcan0 is a real CAN interface, not vcan"),
    ],
)
def test_plan_up_refuses_with_the_reason(state: LinkState, euid: int, needle: str) -> None:
    with pytest.raises(BusError) as info:
        plan_up(state, 72, euid=euid, vcan_loaded=True)
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_plan_down() -> None:
    assert plan_down(ABSENT, euid=1000) == []
    assert plan_down(VCAN_UP_FD, euid=0) == [["ip", "link", "delete", "dev", "vcan0"]]
    with pytest.raises(BusError, match="removing vcan0 needs root"):
        plan_down(VCAN_UP_FD, euid=1000)
    real = LinkState(name="can0", exists=True, is_can=True, is_virtual=False, up=True, mtu=16)
    with pytest.raises(BusError, match="can0 is not a vcan interface"):
        plan_down(real, euid=0)


def _runner(returncode: int, stderr: str = "") -> vcan.Runner:
    def run(argv: object) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(args=argv, returncode=returncode, stdout="",
                                           stderr=stderr)
    return run


def test_apply_turns_a_failing_modprobe_into_no_vcan_module() -> None:
    fatal = "modprobe: FATAL: Module vcan not found in directory /lib/modules/6.18.44\n"
    with pytest.raises(BusError) as info:
        apply([["modprobe", "vcan"]], runner=_runner(1, fatal))
    assert str(info.value).startswith(
        "vcan up: no vcan module for this kernel (modprobe vcan: modprobe: FATAL: Module vcan "
        "not found in directory /lib/modules/6.18.44); install the kernel's extra modules")


def test_apply_names_the_failing_command_and_its_first_error_line() -> None:
    with pytest.raises(BusError, match=r"^vcan: ip link set dev vcan0 up failed: RTNETLINK "
                                       r"answers: Operation not permitted$"):
        apply([["ip", "link", "set", "dev", "vcan0", "up"]],
              runner=_runner(2, "RTNETLINK answers: Operation not permitted\nmore\n"))


def test_apply_missing_tool_names_its_package() -> None:
    def missing(argv: object) -> subprocess.CompletedProcess[str]:
        raise FileNotFoundError(2, "No such file or directory", "modprobe")
    with pytest.raises(BusError, match=r"no 'modprobe' command on PATH \(install kmod\)"):
        apply([["modprobe", "vcan"]], runner=missing)


def _fake_link(sysfs: Path, name: str, *, type_: int, flags: str, mtu: int,
               device: bool) -> None:
    base = sysfs / name
    base.mkdir(parents=True)
    (base / "type").write_text(f"{type_}\n")
    (base / "flags").write_text(f"{flags}\n")
    (base / "mtu").write_text(f"{mtu}\n")
    if device:
        (base / "device").mkdir()


def test_read_link_from_sysfs(tmp_path: Path) -> None:
    # IFF_UP | IFF_RUNNING | IFF_NOARP, as the kernel shows a vcan that is up.
    _fake_link(tmp_path, "vcan0", type_=280, flags="0xc1", mtu=72, device=False)
    _fake_link(tmp_path, "can0", type_=280, flags="0x80", mtu=16, device=True)
    _fake_link(tmp_path, "eth0", type_=1, flags="0x1003", mtu=1500, device=True)
    assert read_link("vcan0", tmp_path) == VCAN_UP_FD
    assert vcan.describe(read_link("vcan0", tmp_path)) == "vcan0: up, vcan, mtu 72 (CAN FD)"
    assert vcan.describe(read_link("can0", tmp_path)) == (
        "can0: down, CAN, mtu 16 (classic CAN only)")
    assert vcan.describe(read_link("eth0", tmp_path)) == "eth0: up, not CAN, mtu 1500 (?)"
    assert read_link("vcan9", tmp_path) == LinkState(name="vcan9", exists=False)


@pytest.mark.parametrize("name", ["", "vcan0;reboot", "a" * 16, "vcan 0"])
def test_bad_interface_names_are_config_errors(name: str) -> None:
    with pytest.raises(ConfigError, match=r"--name .* is not an interface name"):
        check_name(name)


def test_mtu_other_than_16_or_72_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["vcan", "up", "--mtu", "64"])
    assert info.value.code == 2
    assert "invalid choice: 64" in capsys.readouterr().err
