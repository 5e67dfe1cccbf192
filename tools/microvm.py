"""Run a command inside a microVM that has a real SocketCAN `vcan0`.

This machine's kernel (and CI's) has no CAN support (`socket(AF_CAN)` fails with errno 97), so
the real SocketCAN path is exercised in a virtme-ng guest: a distribution kernel (which has
`vcan` and `can-raw` as modules) under qemu with software emulation, seeing the host's root
filesystem read-only. The guest loads `vcan`, brings `vcan0` up with the CAN FD MTU, runs the
command in the project directory with the project's virtualenv, and writes its results into a
host directory shared read-write (`--rwdir`).

Two details matter for speed. `/dev/kvm` exists here but hangs the boot, so emulation (TCG) is
the only option and Python runs one to two orders of magnitude slower than on the host. And
virtme-ng's 9p root is mounted without caching, so every `stat` of an import is a round trip
through emulated virtio; the guest therefore mounts the host root a second time through its own
9p device with `cache=loose` and bind-mounts `/usr`, the virtualenv and the project from it
(the host does not change those while a run lasts).

Prerequisites come from `tools/microvm_setup.sh`; `probe()` says in one line which is missing.
"""

from __future__ import annotations

import os
import platform
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dbc.errors import HilError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SETUP_SCRIPT = PROJECT_ROOT / "tools" / "microvm_setup.sh"
SETUP_HINT = f"run {SETUP_SCRIPT.relative_to(PROJECT_ROOT)} as root"

# The 9p device the guest mounts with caching (see the module docstring).
FAST_ROOT_TAG = "ddev.fastroot"
FAST_ROOT_MOUNT = "/run/ddev-fastroot"
# The CAN FD MTU: struct canfd_frame is 72 bytes (classic struct can_frame is 16).
CANFD_MTU = 72
# Harness bookkeeping inside the results directory; the guest writes these files.
STATE_DIR = ".microvm"
STARTED_FILE = "started"  # guest uptime (s) when the command starts: kernel + init boot time
EXIT_FILE = "exit_status"
CONSOLE_FILE = "console.log"
VCAN_SETUP_FAILED = 125  # guest exit status when vcan0 could not be brought up


class MicroVmUnavailableError(HilError):
    """A prerequisite of the microVM is missing; the message names it and how to get it."""


@dataclass(frozen=True)
class VmTools:
    """What a boot needs, found on this machine."""

    vng: Path
    kernel: Path
    qemu: Path


@dataclass(frozen=True)
class VmRun:
    """Outcome of one boot.

    `returncode` is the guest command's exit status (None when it never finished: boot
    failure, crash or timeout). `wall_s` is the host's wall time for the whole boot;
    `to_command_s` the host's wall time until the guest command started (None if it never
    did); `guest_boot_s` the guest's own uptime at that moment; `compile_s` the host's
    seconds in precompile() before the boot (None when it was not run).
    """

    returncode: int | None
    vng_returncode: int | None
    wall_s: float
    to_command_s: float | None
    guest_boot_s: float | None
    timed_out: bool
    output: str
    results_dir: Path
    compile_s: float | None = None

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.timed_out


def find_kernel(boot: Path = Path("/boot"), modules: Path = Path("/lib/modules")) -> Path | None:
    """Newest kernel image in `boot` whose modules tree has vcan.ko (compressed or not)."""
    candidates = []
    for image in boot.glob("vmlinuz-*"):
        version = image.name.removeprefix("vmlinuz-")
        can_dir = modules / version / "kernel" / "drivers" / "net" / "can"
        if any(can_dir.glob("vcan.ko*")):
            candidates.append(image)
    if not candidates:
        return None
    return max(candidates, key=lambda p: _version_key(p.name.removeprefix("vmlinuz-")))


def _version_key(version: str) -> tuple[int, ...]:
    """Order "6.1.0-58-amd64" numerically ("6.1.0-9" < "6.1.0-58")."""
    parts = []
    for chunk in version.replace("-", ".").split("."):
        digits = "".join(ch for ch in chunk if ch.isdigit())
        parts.append(int(digits) if digits else 0)
    return tuple(parts)


def find_vng() -> Path | None:
    """virtme-ng's `vng`: next to this interpreter (the project venv) first, then on PATH."""
    beside = Path(sys.executable).parent / "vng"
    if beside.is_file() and os.access(beside, os.X_OK):
        return beside
    found = shutil.which("vng")
    return Path(found) if found else None


def _have_static_busybox() -> bool:
    # virtme-ng builds its initramfs from a statically linked busybox and refuses otherwise.
    for candidate in (Path("/usr/bin/busybox"), Path("/bin/busybox")):
        if candidate.is_file():
            with candidate.open("rb") as handle:
                head = handle.read(4096)
            # A dynamic ELF names its interpreter (PT_INTERP) in the first page.
            if b"/lib64/ld-linux" not in head and b"/lib/ld-linux" not in head:
                return True
    return False


def probe() -> VmTools:
    """Find the prerequisites or raise MicroVmUnavailableError naming the first one missing."""
    if platform.system() != "Linux" or platform.machine() != "x86_64":
        raise MicroVmUnavailableError(
            f"microVM needs Linux on x86_64, this is {platform.system()} {platform.machine()}"
        )
    qemu = shutil.which("qemu-system-x86_64")
    if qemu is None:
        raise MicroVmUnavailableError(
            f"no qemu-system-x86_64 on PATH ({SETUP_HINT}, or apt-get install qemu-system-x86)"
        )
    kernel = find_kernel()
    if kernel is None:
        raise MicroVmUnavailableError(
            "no kernel image /boot/vmlinuz-* with a vcan module in /lib/modules "
            f"({SETUP_HINT}, or apt-get install linux-image-amd64)"
        )
    if not os.access(kernel, os.R_OK):
        raise MicroVmUnavailableError(f"{kernel} is not readable by this user (run as root)")
    if not _have_static_busybox():
        raise MicroVmUnavailableError(
            f"no static busybox for virtme-ng's initramfs ({SETUP_HINT}, or apt-get install "
            "busybox-static)"
        )
    vng = find_vng()
    if vng is None:
        raise MicroVmUnavailableError(
            f"no virtme-ng (vng) in {Path(sys.executable).parent} or on PATH "
            f"({SETUP_HINT}, or pip install virtme-ng into the project venv)"
        )
    return VmTools(vng=vng, kernel=kernel, qemu=Path(qemu))


def fast_paths(results_dir: Path) -> list[Path]:
    """Directories the guest re-mounts from the cached 9p root.

    /usr (can-utils, the system libraries), the interpreter's own prefix (its stdlib: under
    /usr for a distribution Python, elsewhere for a pyenv or uv one), the virtualenv and the
    project. A directory that contains the results directory or KERNEL_CACHE is left out: the
    bind mount would hide the shared one.
    """
    venv = Path(sys.prefix).resolve()
    base = Path(sys.base_prefix).resolve()
    paths = [Path("/usr"), base, venv, PROJECT_ROOT]
    shared = [results_dir.resolve(), KERNEL_CACHE.resolve()]
    kept: list[Path] = []
    for path in paths:
        if any(d.is_relative_to(path) for d in shared) or any(path.is_relative_to(k)
                                                               for k in kept):
            continue
        kept.append(path)
    return kept


# What the guest imports from the project; compiled on the host before a boot (precompile()).
PROJECT_PACKAGES = ("dbc", "plant", "ecu", "tools", "tests")
# Importing these compiles every numba kernel of the project (dbc/runtime/jit.py: explicit
# signatures, compiled at import) or loads it from the cache. tests/test_vcan_microvm.py
# checks that no module defining a kernel is missed.
KERNEL_MODULES = ("ecu.estimation.estimator", "plant.vehicle_kernel")
# numba's cache for the guest. Its locators only use a directory they can write to (they probe
# it with a temporary file), and the guest sees the project read-only, so the __pycache__
# entries the host wrote are invisible there and every guest process would compile the kernels
# again at emulation speed (~40x slower). This directory is filled on the host before the boot,
# shared read-write (--rwdir) and named by NUMBA_CACHE_DIR on both sides; the generic CPU
# target (dbc/runtime/jit.py) makes the host's machine code valid on the guest's Nehalem.
# Outside the project and the virtualenv: the guest bind-mounts those read-only over the
# shared directory otherwise (fast_paths leaves out what contains a shared directory).
KERNEL_CACHE = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") \
    / "ddev-hil" / "numba-microvm"


def precompile(project: Path = PROJECT_ROOT, kernel_cache: Path = KERNEL_CACHE) -> float:
    """Write the byte-code of the project and the virtualenv, and the compiled numba kernels
    into `kernel_cache` (build_kernel_cache), on the host; return seconds.

    The guest sees these files read-only, so a module without an up-to-date .pyc is compiled
    again in every guest process, at emulation speed. An editable install is never compiled
    by pip, and this project's workers run with PYTHONDONTWRITEBYTECODE=1, so without this
    every guest process compiled the whole project. compileall writes regardless of that
    variable, and skips files whose .pyc is current (a second call costs only the stats).
    """
    import compileall

    start = time.monotonic()
    dirs = [project / name for name in PROJECT_PACKAGES if (project / name).is_dir()]
    dirs += [Path(p) for p in sys.path if p.startswith(sys.prefix) and p.endswith("-packages")]
    for directory in dirs:
        # quiet=2: only errors; a file that does not compile (a test fixture) is not ours
        # to fail on here, the guest would report it when importing.
        compileall.compile_dir(directory, quiet=2, workers=1)
    build_kernel_cache(project, kernel_cache)
    return time.monotonic() - start


def kernel_cpu_name() -> str:
    """The numba CPU target of host and guest (dbc/runtime/jit.py's default unless set)."""
    return os.environ.get("NUMBA_CPU_NAME", "generic")


def build_kernel_cache(project: Path, cache: Path,
                       modules: Sequence[str] = KERNEL_MODULES) -> list[str]:
    """Compile the kernels of `modules` (those present in `project`) into `cache`; return them.

    One host process imports them with NUMBA_CACHE_DIR=cache: a current entry is a cache hit
    (milliseconds), a stale or missing one is compiled and written. A failure is a HilError
    naming the module and the interpreter's last line of error output."""
    present = [m for m in modules if (project / (m.replace(".", "/") + ".py")).is_file()]
    if not present:
        return []
    cache.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "NUMBA_CPU_NAME": kernel_cpu_name(),
           "PYTHONPATH": os.pathsep.join([str(project), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", "import " + ", ".join(present)], env=env,
                          cwd=str(project), capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise HilError(f"microvm: compiling the kernels of {', '.join(present)} into {cache} "
                       f"failed: {last}")
    return present


def guest_script(command: Sequence[str], results_dir: Path, cwd: Path,
                 binds: Sequence[Path]) -> str:
    """The shell script the guest runs: fast mounts, vcan0 up, the command, its status."""
    state = results_dir / STATE_DIR
    q = shlex.quote
    lines = [
        "#!/bin/sh",
        "# Written by tools/microvm.py; runs as root inside the microVM.",
        f"mkdir -p {FAST_ROOT_MOUNT}",
        f"if mount -t 9p -o ro,trans=virtio,version=9p2000.L,access=any,msize=512000,"
        f"cache=loose {FAST_ROOT_TAG} {FAST_ROOT_MOUNT}; then",
    ]
    lines += [f"  mount --bind {q(FAST_ROOT_MOUNT + str(p))} {q(str(p))}" for p in binds]
    lines += [
        "fi",
        f"if ! {{ modprobe vcan && ip link add dev vcan0 type vcan"
        f" && ip link set dev vcan0 mtu {CANFD_MTU} && ip link set dev vcan0 up; }}; then",
        "  echo 'microvm: could not bring vcan0 up' >&2",
        f"  echo {VCAN_SETUP_FAILED} > {q(str(state / EXIT_FILE))}",
        f"  exit {VCAN_SETUP_FAILED}",
        "fi",
        f"export PATH={q(str(Path(sys.executable).parent))}:$PATH",
        f"export DDEV_VCAN_RESULTS={q(str(results_dir))}",
        # The guest's view of the host files is read-only; do not try to write bytecode.
        "export PYTHONDONTWRITEBYTECODE=1",
        # The kernels the host compiled before the boot (KERNEL_CACHE, shared read-write).
        f"export NUMBA_CACHE_DIR={q(str(KERNEL_CACHE))}",
        f"export NUMBA_CPU_NAME={q(kernel_cpu_name())}",
        f"cut -d' ' -f1 /proc/uptime > {q(str(state / STARTED_FILE))}",
        f"cd {q(str(cwd))}",
        shlex.join(command),
        "status=$?",
        f"echo $status > {q(str(state / EXIT_FILE))}",
        "exit $status",
        "",
    ]
    return "\n".join(lines)


def vng_argv(tools: VmTools, script: Path, results_dir: Path, memory_mb: int,
             cpus: int) -> list[str]:
    """The virtme-ng command line for one boot."""
    qemu_opts = (
        f"-fsdev local,id=ddevfast,path=/,security_model=none,readonly=on,multidevs=remap "
        f"-device virtio-9p-pci,fsdev=ddevfast,mount_tag={FAST_ROOT_TAG} "
        # vng asks for "-cpu max"; under TCG that makes glibc pick AVX2 string functions,
        # which qemu emulates slowly. Plain "qemu64" is too old: NumPy 2.x wheels need
        # x86-64-v2 (SSE4.2, POPCNT) and die with SIGILL on import. Nehalem is x86-64-v2
        # without AVX, so it keeps the fast boot.
        "-cpu Nehalem "
        # Multi-threaded TCG: one host thread per vCPU, so a two-vCPU guest runs two things
        # at once (qemu's default for an x86 guest on an x86 host, said here so that it is
        # not left to the build; vng passes no -accel without KVM).
        "-accel tcg,thread=multi"
    )
    return [
        str(tools.vng), "--run", str(tools.kernel),
        "--disable-kvm",  # /dev/kvm exists on these machines but hangs the boot
        "--user", "root",
        "--memory", f"{memory_mb}M",
        "--cpus", str(cpus),
        "--rwdir", str(results_dir),
        "--rwdir", str(KERNEL_CACHE),
        f"--qemu-opts={qemu_opts}",
        "--exec", f"sh {shlex.quote(str(script))}",
    ]


def run(command: Sequence[str], results_dir: Path, timeout_s: float, *,
        memory_mb: int = 1024, cpus: int = 1, cwd: Path = PROJECT_ROOT,
        tools: VmTools | None = None, compile_first: bool = True,
        binds: Sequence[Path] | None = None) -> VmRun:
    """Boot once, run `command` in `cwd` with vcan0 up, and return when the guest is gone.

    One vCPU by default: with two, the guest's vcan delivered frames out of order to one of
    two listening sockets (measured: two frames swapped in candump's log, not in the other
    listener). The likely mechanism: vcan hands each frame to the receive backlog of the
    sending CPU; when the sender migrates and the emulated CPU holding the earlier frame is
    preempted by the busy host, the later frame overtakes it. A command that uses two vCPUs
    (the vcan suite's DLC) pins each sender to one CPU.

    The guest sees `results_dir` read-write at the same path (and as $DDEV_VCAN_RESULTS).
    After `timeout_s` the whole qemu process group is killed and `timed_out` is set.
    `compile_first` runs precompile() on the host before the boot (its seconds are in
    `compile_s`); `binds` replaces fast_paths() (for measuring what the cached mounts save).
    """
    if not command:
        raise HilError("microvm: no command given to run inside the VM")
    if timeout_s <= 0:
        raise HilError(f"microvm: timeout must be > 0 s, got {timeout_s}")
    tools = tools or probe()
    results_dir = results_dir.resolve()
    state = results_dir / STATE_DIR
    state.mkdir(parents=True, exist_ok=True)
    for stale in (STARTED_FILE, EXIT_FILE):
        (state / stale).unlink(missing_ok=True)
    script = state / "guest.sh"
    compile_s = precompile() if compile_first else None
    KERNEL_CACHE.mkdir(parents=True, exist_ok=True)  # vng refuses a missing --rwdir
    binds = fast_paths(results_dir) if binds is None else binds
    script.write_text(guest_script(command, results_dir, cwd, binds))
    argv = vng_argv(tools, script, results_dir, memory_mb, cpus)

    env = dict(os.environ)
    # vng calls virtme-run by name; it lives next to vng in the venv.
    env["PATH"] = f"{tools.vng.parent}{os.pathsep}{env.get('PATH', '')}"
    console = state / CONSOLE_FILE
    start = time.monotonic()
    to_command_s: float | None = None
    timed_out = False
    with console.open("wb") as log:
        # Own session: on timeout the whole group (vng, virtme-run, qemu) is ended together.
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, env=env, cwd=str(cwd),
                                start_new_session=True)
        while proc.poll() is None:
            now = time.monotonic() - start
            if to_command_s is None and (state / STARTED_FILE).exists():
                to_command_s = now
            if now > timeout_s:
                timed_out = True
                _kill_group(proc)
                break
            time.sleep(0.2)
    wall_s = time.monotonic() - start
    if to_command_s is None and (state / STARTED_FILE).exists():
        to_command_s = wall_s  # started and finished between two polls
    return VmRun(
        returncode=None if timed_out else _read_int(state / EXIT_FILE),
        vng_returncode=proc.returncode,
        wall_s=wall_s,
        to_command_s=to_command_s,
        guest_boot_s=_read_float(state / STARTED_FILE),
        timed_out=timed_out,
        output=console.read_text(errors="replace"),
        results_dir=results_dir,
        compile_s=compile_s,
    )


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        proc.wait()


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (FileNotFoundError, ValueError):
        return None


def _read_float(path: Path) -> float | None:
    try:
        return float(path.read_text().strip())
    except (FileNotFoundError, ValueError):
        return None
