#!/usr/bin/env python3
"""Run commands against a real SocketCAN ``vcan0`` inside a throwaway qemu VM.

The kernels of the build and CI machines have no CAN support, so ``vcan0``
cannot exist on the host.  This module boots Debian's stock kernel under qemu
(software emulation, TCG), mounts the host's root file system read-only under
a tmpfs overlay (9p), creates and brings up ``vcan0`` and runs one command in
it -- the host's own Python, virtual environment and can-utils, called by their
real paths.  See ``shared/design/vcan-vm.md`` for the facts it is built on.

Standard library only.  Python API::

    from tests.vcan import vm          # or: import vm (tests/vcan on sys.path)
    vm.prepare()                       # idempotent: host packages, kernel, initramfs
    ok, why = vm.available()           # can real SocketCAN be used here?
    rc, out, err = vm.run(["candump", "-L", "-n", "1", "vcan0"], cwd=".", timeout=60)

Command line::

    python tests/vcan/vm.py prepare [--force]
    python tests/vcan/vm.py status
    python tests/vcan/vm.py run [--cwd DIR] [--timeout S] [--writable DIR] -- CMD [ARG...]

``run -- CMD ARG...`` executes the argument vector directly; a single argument
(``run -- 'candump -L vcan0 & sleep 1; cansend vcan0 123#00'``) is a shell
command line run by ``/bin/sh -c``.

Environment variables:

``DCDIAG_VCAN_CACHE``    cache folder (default ``$XDG_CACHE_HOME/dcdiag-vcan``,
                         i.e. ``~/.cache/dcdiag-vcan``); never inside the repo.
``DCDIAG_VCAN_MACHINE``  ``microvm`` (default when the host TSC frequency is
                         known) or ``pc`` (slower by ~1 s a boot, never hangs).
``DCDIAG_VCAN_TSC_KHZ``  override the TSC frequency read on the host.
``DCDIAG_VCAN_QEMU``     qemu binary (default ``qemu-system-x86_64``).
``DCDIAG_VCAN_DEBUG``    ``1``: keep each run folder (console log, qemu log).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import ctypes
import errno
import fcntl
import hashlib
import io
import json
import lzma
import mmap
import os
import re
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tarfile
import tempfile
import time
import zlib

HOST_PACKAGES = ("qemu-system-x86", "busybox-static", "can-utils")
# The binaries those packages must provide (checked, so a half install is seen).
HOST_BINARIES = ("qemu-system-x86_64", "busybox", "candump", "cansend", "canplayer")
KERNEL_META_PACKAGE = "linux-image-amd64"

# Modules wanted in the guest; their dependencies are resolved from each
# module's own .modinfo section (the package has no modules.dep), which gives
# the documented order: virtio_ring virtio virtio_mmio / virtio_pci...,
# 9pnet 9pnet_virtio netfs fscache 9p overlay, can can-raw can-bcm can-dev vcan.
ROOT_MODULES = (
    "virtio_mmio",          # -M microvm transport
    "virtio_pci",           # -M pc transport
    "9pnet_virtio",
    "9p",
    "overlay",
    "can-raw",
    "can-bcm",              # python-can's send_periodic (BCM)
    "can-gw",
    "can-isotp",
    "vcan",
    "vxcan",                # a CAN "veth" pair, for tests that want two ends
)
# Folders of the kernel's module tree the roots and their dependencies live in:
# only these are unpacked from the (70 MB, 400 MB unpacked) kernel package.
MODULE_DIRS = (
    "kernel/drivers/virtio/",
    "kernel/net/9p/",
    "kernel/fs/9p/",
    "kernel/fs/netfs/",
    "kernel/fs/fscache/",
    "kernel/fs/overlayfs/",
    "kernel/net/can/",
    "kernel/drivers/net/can/vcan.ko",
    "kernel/drivers/net/can/vxcan.ko",
    "kernel/drivers/net/can/dev/",
)

# Bump when the layout of the cache changes (the init script is hashed itself).
CACHE_FORMAT = 1
MSIZE = 512000
CONSOLE_TAIL_LINES = 40


class VMError(RuntimeError):
    """The VM could not be prepared or did not run the command to its end."""


class PrepareError(VMError):
    """prepare() failed (missing packages, no kernel, ...)."""


class RunTimeout(VMError):
    """The hard time-out expired; qemu (or the host command) was killed.

    ``stdout``/``stderr`` hold what the command had written so far,
    ``console`` the tail of the VM's serial console.
    """

    def __init__(self, message: str, stdout: str = "", stderr: str = "", console: str = ""):
        super().__init__(message)
        self.stdout = stdout
        self.stderr = stderr
        self.console = console


class RunResult(collections.namedtuple("RunResult", "returncode stdout stderr")):
    """``(exit_code, stdout, stderr)``; also ``.seconds`` (wall time of the
    whole boot-run-power-off) and ``.console`` (serial console, VM only)."""

    seconds: float = 0.0
    console: str = ""


# --------------------------------------------------------------------------
# small helpers


def _log(msg: str) -> None:
    print(f"[dcdiag-vcan] {msg}", file=sys.stderr, flush=True)


def default_cache_dir() -> str:
    env = os.environ.get("DCDIAG_VCAN_CACHE")
    if env:
        return os.path.abspath(os.path.expanduser(env))
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "dcdiag-vcan")


def _qemu_binary() -> str:
    return os.environ.get("DCDIAG_VCAN_QEMU", "qemu-system-x86_64")


def _atomic_write(path: str, data: bytes, mode: int = 0o644) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(data)
    os.chmod(tmp, mode)
    os.replace(tmp, path)


def _tail(text: str, lines: int = CONSOLE_TAIL_LINES) -> str:
    return "\n".join(text.splitlines()[-lines:])


def _read_text(path: str) -> str:
    try:
        with open(path, "rb") as f:
            return f.read().decode("utf-8", "replace")
    except OSError:
        return ""


@contextlib.contextmanager
def _locked(path: str):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# --------------------------------------------------------------------------
# ELF bits (64-bit little-endian only: x86_64 kernels, modules, busybox)


def _elf_sections(data: bytes) -> dict[str, bytes]:
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError("not a 64-bit little-endian ELF file")
    e_shoff, = struct.unpack_from("<Q", data, 0x28)
    e_shentsize, e_shnum, e_shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    headers = []
    for i in range(e_shnum):
        name, _type, _flags, _addr, offset, size = struct.unpack_from(
            "<IIQQQQ", data, e_shoff + i * e_shentsize)
        headers.append((name, offset, size))
    _, str_off, str_size = headers[e_shstrndx]
    strtab = data[str_off:str_off + str_size]
    out = {}
    for name, offset, size in headers:
        end = strtab.find(b"\0", name)
        out[strtab[name:end].decode()] = data[offset:offset + size]
    return out


def module_info(path: str) -> dict[str, str]:
    """The ``key=value`` strings of a kernel module's .modinfo section."""
    with open(path, "rb") as f:
        data = f.read()
    info: dict[str, str] = {}
    for item in _elf_sections(data).get(".modinfo", b"").split(b"\0"):
        if b"=" in item:
            key, _, value = item.decode("utf-8", "replace").partition("=")
            info.setdefault(key, value)
    return info


def _elf_is_static(path: str) -> bool:
    with open(path, "rb") as f:
        data = f.read(1 << 16)
    if data[:4] != b"\x7fELF" or data[4] != 2:
        return False
    e_phoff, = struct.unpack_from("<Q", data, 0x20)
    e_phentsize, e_phnum = struct.unpack_from("<HH", data, 0x36)
    for i in range(e_phnum):
        p_type, = struct.unpack_from("<I", data, e_phoff + i * e_phentsize)
        if p_type == 3:     # PT_INTERP: needs a dynamic loader
            return False
    return True


def extract_vmlinux(vmlinuz: bytes) -> bytes:
    """The uncompressed ELF kernel inside a bzImage (xz payload; gzip too).

    Booting the ELF saves ~5 s per boot under TCG compared with the bzImage,
    whose decompressor runs emulated.
    """
    for magic, kind in ((b"\xfd7zXZ\x00", "xz"), (b"\x1f\x8b\x08", "gzip")):
        pos = vmlinuz.find(magic)
        while pos != -1:
            try:
                if kind == "xz":
                    out = lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(vmlinuz[pos:])
                else:
                    out = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(vmlinuz[pos:])
            except (lzma.LZMAError, zlib.error):
                out = b""
            if out[:4] == b"\x7fELF":
                return out
            pos = vmlinuz.find(magic, pos + 1)
    raise PrepareError("no xz or gzip ELF payload found in vmlinuz "
                       "(a zstd- or lz4-compressed kernel is not supported)")


# --------------------------------------------------------------------------
# the host's TSC frequency (tsc_early_khz=, against microvm's PIT-calibration hang)


def _tsc_from_dmesg() -> float | None:
    try:
        out = subprocess.run(["dmesg"], capture_output=True, text=True, timeout=10,
                             stdin=subprocess.DEVNULL).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    refined = re.findall(r"tsc: Refined TSC clocksource calibration: ([0-9.]+) MHz", out)
    detected = re.findall(r"tsc: Detected ([0-9.]+) MHz processor", out)
    for found in (refined, detected):
        if found:
            return float(found[-1]) * 1000.0
    return None


def _tsc_by_timing() -> float | None:
    """Time rdtsc against CLOCK_MONOTONIC_RAW (x86_64 only, via ctypes)."""
    if os.uname().machine != "x86_64":
        return None
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
        if "constant_tsc" not in flags:
            return None
        code = bytes.fromhex("0f31" "48c1e220" "4809d0" "c3")  # rdtsc; shl rdx,32; or rax,rdx; ret
        buf = mmap.mmap(-1, mmap.PAGESIZE, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        buf.write(code)
        addr = ctypes.addressof(ctypes.c_char.from_buffer(buf))
        rdtsc = ctypes.CFUNCTYPE(ctypes.c_uint64)(addr)
        samples = []
        for _ in range(3):
            t0, c0 = time.clock_gettime_ns(time.CLOCK_MONOTONIC_RAW), rdtsc()
            time.sleep(0.05)
            t1, c1 = time.clock_gettime_ns(time.CLOCK_MONOTONIC_RAW), rdtsc()
            samples.append((c1 - c0) / (t1 - t0) * 1e6)   # kHz
        return sorted(samples)[1]
    except Exception:   # noqa: BLE001 -- W^X policies, seccomp: just give up
        return None


def host_tsc_khz() -> int | None:
    """The host's TSC frequency in kHz, or None when it cannot be found."""
    env = os.environ.get("DCDIAG_VCAN_TSC_KHZ")
    if env:
        return int(float(env))
    try:
        with open("/sys/devices/system/cpu/cpu0/tsc_freq_khz") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        pass
    for probe in (_tsc_from_dmesg, _tsc_by_timing):
        khz = probe()
        if khz and khz > 100_000:
            return int(round(khz))
    return None


# --------------------------------------------------------------------------
# host SocketCAN check


def host_socketcan() -> tuple[bool, str]:
    """Whether the host itself has SocketCAN and a ``vcan0``."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False, "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return False, f"the host kernel has no SocketCAN (socket(AF_CAN) failed: {e.strerror}, errno {e.errno})"
    try:
        if not os.path.exists("/sys/class/net/vcan0"):
            return False, "the host has SocketCAN but no vcan0"
        try:
            s.bind(("vcan0",))
        except OSError as e:
            return False, f"the host's vcan0 cannot be bound: {e.strerror}"
        with open("/sys/class/net/vcan0/operstate") as f:
            state = f.read().strip()
        if state not in ("up", "unknown"):
            return False, f"the host's vcan0 is {state}"
        return True, "the host has SocketCAN and vcan0 is up"
    finally:
        s.close()


# --------------------------------------------------------------------------
# prepare()


def _run_cmd(args: list[str], **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive", LC_ALL="C")
    return subprocess.run(args, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          env=env, **kw)


def _apt_lists_present() -> bool:
    lists = "/var/lib/apt/lists"
    try:
        return any("Packages" in n for n in os.listdir(lists))
    except OSError:
        return False


class _Apt:
    """apt-get with one ``apt-get update`` at most, and only when needed."""

    def __init__(self) -> None:
        self.updated = False

    def update(self) -> None:
        if self.updated:
            return
        _log("apt-get update")
        r = _run_cmd(["apt-get", "update", "-q"])
        if r.returncode != 0:
            raise PrepareError(f"apt-get update failed:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
        self.updated = True

    def run(self, args: list[str], what: str, cwd: str | None = None) -> subprocess.CompletedProcess:
        if not _apt_lists_present():
            self.update()
        r = _run_cmd(args, cwd=cwd)
        if r.returncode != 0 and not self.updated:
            _log(f"{what} failed; retrying after apt-get update")
            self.update()
            r = _run_cmd(args, cwd=cwd)
        if r.returncode != 0:
            raise PrepareError(f"{what} failed:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
        return r


def _missing_host_packages() -> list[str]:
    missing = []
    for pkg in HOST_PACKAGES:
        r = _run_cmd(["dpkg-query", "-W", "-f=${Status}", pkg])
        if r.returncode != 0 or "install ok installed" not in r.stdout:
            missing.append(pkg)
    return missing


def _missing_binaries() -> list[str]:
    names = [_qemu_binary() if b == "qemu-system-x86_64" else b for b in HOST_BINARIES]
    return [b for b in names if not shutil.which(b)]


def _busybox_path() -> str:
    for cand in ("/bin/busybox", "/usr/bin/busybox", shutil.which("busybox") or ""):
        if cand and os.path.exists(cand) and _elf_is_static(cand):
            return os.path.realpath(cand)
    raise PrepareError("no statically linked busybox found (apt-get install busybox-static)")


def _host_ready() -> bool:
    if _missing_binaries():
        return False
    try:
        _busybox_path()
    except PrepareError:
        return False
    return True


def _install_host_packages(apt: _Apt) -> None:
    """apt-get install what is missing (judged by the binaries, then dpkg)."""
    if _host_ready():
        return
    missing = _missing_host_packages() if shutil.which("dpkg-query") else []
    missing = missing or list(HOST_PACKAGES)
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        raise PrepareError(
            "missing on the host: {}; as root run: apt-get install "
            "--no-install-recommends {}".format(
                ", ".join(_missing_binaries() or ["a static busybox"]), " ".join(HOST_PACKAGES)))
    _log("apt-get install --no-install-recommends " + " ".join(missing))
    apt.run(["apt-get", "install", "-y", "-q", "--no-install-recommends", *missing],
            "apt-get install " + " ".join(missing))
    if not _host_ready():
        raise PrepareError("after apt-get install {}, still missing: {}".format(
            " ".join(missing), ", ".join(_missing_binaries() or ["a static busybox"])))


def _kernel_package_name(apt: _Apt) -> str:
    def lookup() -> str | None:
        r = _run_cmd(["apt-cache", "depends", KERNEL_META_PACKAGE])
        m = re.search(r"Depends:\s*(linux-image-\S+)", r.stdout)
        return m.group(1) if m else None

    if not _apt_lists_present():
        apt.update()
    name = lookup()
    if name is None and not apt.updated:
        apt.update()
        name = lookup()
    if name is None:
        raise PrepareError(f"apt-cache depends {KERNEL_META_PACKAGE} names no linux-image package")
    return name


def _download_kernel(apt: _Apt, workdir: str) -> tuple[str, str]:
    """``apt-get download`` the kernel that linux-image-amd64 depends on."""
    name = _kernel_package_name(apt)
    args = ["apt-get", "download", "-q", name]
    if os.geteuid() == 0:
        # the _apt user cannot write into a root-owned cache folder
        args[1:1] = ["-o", "APT::Sandbox::User=root"]
    _log(f"apt-get download {name}")
    try:
        apt.run(args, f"apt-get download {name}", cwd=workdir)
    except PrepareError:
        # a stale list names a kernel the mirror no longer has: the update
        # inside apt.run may have changed the name; look it up once more
        name2 = _kernel_package_name(apt)
        if name2 == name:
            raise
        args[-1] = name = name2
        apt.run(args, f"apt-get download {name}", cwd=workdir)
    debs = [f for f in os.listdir(workdir) if f.startswith(name + "_") and f.endswith(".deb")]
    if not debs:
        raise PrepareError(f"apt-get download {name} left no .deb in {workdir}")
    return name, os.path.join(workdir, debs[0])


def _unpack_kernel(deb: str, dest: str) -> str:
    """Unpack vmlinuz, config and the module folders we need from the .deb.

    Equivalent to ``dpkg -x`` restricted to those members (``dpkg-deb
    --fsys-tarfile`` streamed through tarfile): the whole package unpacks to
    ~400 MB, these parts to ~10 MB, and some of these machines have little
    free disk.  Returns the kernel release (e.g. ``6.1.0-58-amd64``).
    """
    proc = subprocess.Popen(["dpkg-deb", "--fsys-tarfile", deb], stdout=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    release = None
    try:
        with tarfile.open(fileobj=proc.stdout, mode="r|") as tar:
            for member in tar:
                name = member.name.lstrip("./")
                keep = False
                if re.fullmatch(r"boot/(vmlinuz|config)-.+", name) and member.isfile():
                    keep = True
                    release = name.split("-", 1)[1]
                m = re.match(r"lib/modules/([^/]+)/(.+)", name)
                if m and member.isfile() and m.group(2).startswith(MODULE_DIRS):
                    keep = True
                if not keep:
                    continue
                target = os.path.join(dest, name)
                os.makedirs(os.path.dirname(target), exist_ok=True)
                src = tar.extractfile(member)
                assert src is not None
                with open(target, "wb") as out:
                    shutil.copyfileobj(src, out)
    finally:
        proc.stdout.close()
        rc = proc.wait()
    if rc != 0:
        raise PrepareError(f"dpkg-deb --fsys-tarfile {deb} failed with exit code {rc}")
    if release is None:
        raise PrepareError(f"{deb} holds no boot/vmlinuz-*")
    return release


def _resolve_modules(moddir: str) -> list[tuple[str, str]]:
    """Modules to load, dependencies first: [(name, path relative to moddir)]."""
    index: dict[str, str] = {}
    for root, _dirs, files in os.walk(moddir):
        for f in files:
            if f.endswith(".ko"):
                path = os.path.join(root, f)
                index[f[:-3].replace("-", "_")] = path
    infos = {name: module_info(path) for name, path in index.items()}
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(name: str, chain: tuple[str, ...]) -> None:
        key = name.replace("-", "_")
        if state.get(key) == 2:
            return
        if state.get(key) == 1:
            raise PrepareError(f"module dependency cycle: {' -> '.join(chain)}")
        if key not in index:
            raise PrepareError(
                f"kernel module {name} (needed by {' -> '.join(chain) or 'the VM'}) is not in "
                f"the unpacked module folders {MODULE_DIRS}; add its folder to MODULE_DIRS")
        state[key] = 1
        for dep in filter(None, infos[key].get("depends", "").split(",")):
            visit(dep, chain + (name,))
        state[key] = 2
        order.append(key)

    for root_mod in ROOT_MODULES:
        visit(root_mod, ())
    return [(os.path.basename(index[k])[:-3], os.path.relpath(index[k], moddir)) for k in order]


# The init script (PID 1 in the initramfs).  /mnt/run is the writable 9p run
# folder; the host writes init.conf (sourced) and cmd.sh (the command) into it.
INIT_SCRIPT = r"""#!/bin/busybox sh
export PATH=/bin
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev 2>/dev/null
exec </dev/null >/dev/console 2>&1
log() { read -r up _ < /proc/uptime; echo "dcdiag-vcan [$up]: $*"; }
halt_now() { sync; reboot -f; sleep 5; echo o > /proc/sysrq-trigger; }
fail() {
    log "FAILED: $*"
    [ -d /mnt/run/.ok ] && echo "$*" > /mnt/run/init-error
    halt_now
}
log "init started"
while read -r m; do
    insmod "/lib/modules/$m" || fail "insmod $m"
done < /etc/modules.load
O9P="trans=virtio,version=9p2000.L,msize=MSIZE"
log "modules loaded"
mount -t 9p -o "$O9P,cache=none" run /mnt/run || fail "mount of the run folder (9p tag run)"
mkdir -p /mnt/run/.ok
. /mnt/run/init.conf || fail "init.conf"
mount -t 9p -o "$O9P,cache=loose,ro" hostroot /mnt/host || fail "mount of the host root (9p)"
mount -t tmpfs -o mode=0755 overlay-rw /mnt/rw || fail "tmpfs"
mkdir -p /mnt/rw/upper /mnt/rw/work
mount -t overlay overlay -o lowerdir=/mnt/host,upperdir=/mnt/rw/upper,workdir=/mnt/rw/work /newroot \
    || fail "overlay mount"
R=/newroot
mount -t proc proc $R/proc || fail "proc"
mount -t sysfs sysfs $R/sys || fail "sysfs"
mount -t devtmpfs devtmpfs $R/dev || fail "devtmpfs"
mkdir -p $R/dev/pts $R/dev/shm
mount -t devpts -o newinstance,ptmxmode=0666 devpts $R/dev/pts
mount -t tmpfs -o mode=1777 shm $R/dev/shm
mount -t tmpfs -o mode=0755 run $R/run
mkdir -p $R/run/dcdiag-vcan/bin
cp /bin/busybox $R/run/dcdiag-vcan/busybox
ln -s ../busybox $R/run/dcdiag-vcan/bin/ip
mkdir -p "$R$RUN_PATH" && mount --move /mnt/run "$R$RUN_PATH" || fail "moving the run folder"
OUT="$R$RUN_PATH"
n=0
for share in $SHARES; do
    mkdir -p "$R$share"
    mount -t 9p -o "$O9P,cache=none" "share$n" "$R$share" || fail "mount of share $share"
    n=$((n+1))
done
[ -n "$CLOCK" ] && date -s "@$CLOCK" >/dev/null
hostname dcdiag-vcan
ip link set lo up
ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan"
ip link set up vcan0 || fail "ip link set up vcan0"
log "vcan0 up; running the command"
chroot $R /run/dcdiag-vcan/busybox sh "$RUN_PATH/cmd.sh" >"$OUT/stdout" 2>"$OUT/stderr" </dev/null
echo $? > "$OUT/rc.tmp" && mv "$OUT/rc.tmp" "$OUT/rc"
log "command exited"
halt_now
""".replace("MSIZE", str(MSIZE))


def _cpio_newc(entries: list[tuple[str, int, bytes, int, int]]) -> bytes:
    """entries: (name, mode, data, rdevmajor, rdevminor)."""
    out = io.BytesIO()
    ino = 1
    for name, mode, data, rmaj, rmin in entries + [("TRAILER!!!", 0, b"", 0, 0)]:
        nameb = name.encode() + b"\0"
        nlink = 2 if (mode & 0o170000) == 0o040000 else 1
        fields = (ino, mode, 0, 0, nlink, 0, len(data), 0, 0, rmaj, rmin, len(nameb), 0)
        out.write(b"070701" + b"".join(b"%08X" % v for v in fields))
        out.write(nameb)
        out.write(b"\0" * (-(110 + len(nameb)) % 4))
        out.write(data)
        out.write(b"\0" * (-len(data) % 4))
        ino += 1
    return out.getvalue()


def _build_initramfs(moddir: str, modules: list[tuple[str, str]], busybox: str) -> bytes:
    d, f, c, l = 0o040755, 0o100644, 0o020600, 0o120777
    entries = [(p, d, b"", 0, 0) for p in
               ("bin", "dev", "etc", "lib", "lib/modules", "mnt", "mnt/host", "mnt/rw",
                "mnt/run", "newroot", "proc", "sys", "tmp", "root")]
    entries += [("dev/console", c, b"", 5, 1), ("dev/null", 0o020666, b"", 1, 3)]
    with open(busybox, "rb") as fh:
        entries.append(("bin/busybox", 0o100755, fh.read(), 0, 0))
    entries.append(("bin/sh", l, b"busybox", 0, 0))
    entries.append(("init", 0o100755, INIT_SCRIPT.encode(), 0, 0))
    load = []
    for name, rel in modules:
        with open(os.path.join(moddir, rel), "rb") as fh:
            entries.append((f"lib/modules/{name}.ko", f, fh.read(), 0, 0))
        load.append(f"{name}.ko\n")
    entries.append(("etc/modules.load", f, "".join(load).encode(), 0, 0))
    return _cpio_newc(entries)


def _initramfs_key(busybox: str) -> str:
    st = os.stat(busybox)
    h = hashlib.sha256()
    h.update(INIT_SCRIPT.encode())
    h.update(repr((CACHE_FORMAT, ROOT_MODULES, busybox, st.st_size, int(st.st_mtime))).encode())
    return h.hexdigest()[:16]


def _stamp(cache_dir: str) -> dict | None:
    try:
        with open(os.path.join(cache_dir, "stamp.json")) as f:
            stamp = json.load(f)
    except (OSError, ValueError):
        return None
    for key in ("vmlinux", "initramfs"):
        if not os.path.isfile(os.path.join(cache_dir, stamp.get(key, "\0"))):
            return None
    return stamp


def is_prepared(cache_dir: str | None = None) -> bool:
    cache_dir = cache_dir or default_cache_dir()
    stamp = _stamp(cache_dir)
    if stamp is None or stamp.get("format") != CACHE_FORMAT:
        return False
    try:
        return stamp.get("initramfs_key") == _initramfs_key(_busybox_path())
    except PrepareError:
        return False


def prepare(cache_dir: str | None = None, *, install: bool = True, force: bool = False) -> str:
    """Make everything the VM needs; return the cache folder.

    Idempotent: a second call finds the stamp and does nothing (no apt, no
    network).  ``install=False`` never runs apt-get install (raises instead
    when host packages are missing).  ``force=True`` rebuilds the kernel part.
    """
    cache_dir = os.path.abspath(cache_dir or default_cache_dir())
    if not force and _host_ready() and is_prepared(cache_dir):
        return cache_dir
    with _locked(os.path.join(cache_dir, ".lock")):
        if not force and _host_ready() and is_prepared(cache_dir):
            return cache_dir
        t0 = time.monotonic()
        apt = _Apt()
        if install:
            _install_host_packages(apt)
        elif not _host_ready():
            raise PrepareError("missing on the host: " +
                               ", ".join(_missing_binaries() or ["a static busybox"]) +
                               "; run: python tests/vcan/vm.py prepare")
        busybox = _busybox_path()
        stamp = _stamp(cache_dir) or {}
        kdir = os.path.join(cache_dir, "kernel")
        if force or stamp.get("format") != CACHE_FORMAT or not os.path.isdir(kdir):
            scratch = tempfile.mkdtemp(prefix="unpack-", dir=cache_dir)
            try:
                package, deb = _download_kernel(apt, scratch)
                unpacked = os.path.join(scratch, "x")
                release = _unpack_kernel(deb, unpacked)
                with open(os.path.join(unpacked, "boot", f"vmlinuz-{release}"), "rb") as fh:
                    vmlinux = extract_vmlinux(fh.read())
                newk = os.path.join(scratch, "kernel")
                os.makedirs(newk)
                _atomic_write(os.path.join(newk, "vmlinux"), vmlinux)
                shutil.copy(os.path.join(unpacked, "boot", f"config-{release}"),
                            os.path.join(newk, "config"))
                os.rename(os.path.join(unpacked, "lib", "modules", release),
                          os.path.join(newk, "modules"))
                if os.path.isdir(kdir):
                    shutil.rmtree(kdir)
                os.rename(newk, kdir)
                stamp = {"format": CACHE_FORMAT, "kernel_package": package,
                         "kernel_release": release, "kernel_deb": os.path.basename(deb),
                         "vmlinux": "kernel/vmlinux"}
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
        moddir = os.path.join(kdir, "modules")
        modules = _resolve_modules(moddir)
        _atomic_write(os.path.join(cache_dir, "initramfs.cpio"),
                      _build_initramfs(moddir, modules, busybox))
        stamp.update(initramfs="initramfs.cpio", initramfs_key=_initramfs_key(busybox),
                     modules=[n for n, _ in modules], busybox=busybox,
                     prepared_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                     prepare_seconds=round(time.monotonic() - t0, 2))
        _atomic_write(os.path.join(cache_dir, "stamp.json"),
                      (json.dumps(stamp, indent=2) + "\n").encode())
        _log(f"prepared {cache_dir} ({stamp['kernel_package']}, "
             f"{len(modules)} modules) in {time.monotonic() - t0:.1f} s")
        return cache_dir


# --------------------------------------------------------------------------
# available()


def status(cache_dir: str | None = None) -> tuple[str, str]:
    """``(mode, reason)`` with mode one of ``host`` (the host has SocketCAN and
    vcan0), ``vm`` (prepared), ``vm-unprepared`` (host packages present,
    kernel/initramfs not built yet), ``installable`` (root with apt-get: prepare()
    can install what is missing) or ``unavailable``."""
    ok, why = host_socketcan()
    if ok:
        return "host", why
    cache_dir = cache_dir or default_cache_dir()
    missing = _missing_binaries()
    if not missing:
        try:
            _busybox_path()
        except PrepareError as e:
            missing = [str(e)]
    if not missing:
        if is_prepared(cache_dir):
            return "vm", f"qemu VM with vcan0 ({why}); cache {cache_dir}"
        return "vm-unprepared", (f"{why}; qemu present, VM cache {cache_dir} not built yet "
                                 "(python tests/vcan/vm.py prepare)")
    if os.geteuid() == 0 and shutil.which("apt-get"):
        return "installable", (f"{why}; missing {', '.join(missing)}: "
                               "python tests/vcan/vm.py prepare installs them")
    return "unavailable", (f"{why}; and no VM: missing {', '.join(missing)} "
                           f"(apt-get install --no-install-recommends {' '.join(HOST_PACKAGES)})")


def available(cache_dir: str | None = None) -> tuple[bool, str]:
    """(True, reason) when real SocketCAN can be had here: on the host, or in
    the VM (prepared, or preparable by prepare())."""
    mode, why = status(cache_dir)
    return mode != "unavailable", why


# --------------------------------------------------------------------------
# run()


def _guest_env(env: dict[str, str] | None) -> dict[str, str]:
    env = dict(os.environ if env is None else env)
    path = [p for p in env.get("PATH", "/usr/local/bin:/usr/bin:/bin").split(":") if p]
    for extra in ("/usr/local/sbin", "/usr/sbin", "/sbin", "/run/dcdiag-vcan/bin"):
        if extra not in path:
            path.append(extra)
    env["PATH"] = ":".join(path)
    return env


def _cmd_script(command: list[str] | str, cwd: str, env: dict[str, str]) -> str:
    q = shlex.quote
    if isinstance(command, str):
        shell = "/bin/sh" if os.path.exists("/bin/sh") else "/run/dcdiag-vcan/busybox sh"
        argv = shell.split() + ["-c", command]
    else:
        argv = [str(a) for a in command]
        if not argv:
            raise ValueError("empty command")
    assigns = " ".join(q(f"{k}={v}") for k, v in env.items() if "=" not in k and "\0" not in v)
    return (f"cd {q(cwd)} || exit 125\n"
            f"exec /run/dcdiag-vcan/busybox env -i {assigns} {' '.join(q(a) for a in argv)}\n")


class VMRunner:
    """Boots one VM per run() call; VMs are independent (each its own vcan0)."""

    kind = "vm"
    disposable = True       # the command may break vcan0: the VM is thrown away

    def __init__(self, cache_dir: str | None = None, machine: str | None = None,
                 memory_mb: int = 1024, smp: int = 2):
        self.cache_dir = os.path.abspath(cache_dir or default_cache_dir())
        self.tsc_khz = host_tsc_khz()
        self.machine = machine or os.environ.get("DCDIAG_VCAN_MACHINE") or (
            "microvm" if self.tsc_khz else "pc")
        if self.machine not in ("microvm", "pc"):
            raise ValueError(f"machine must be microvm or pc, not {self.machine!r}")
        self.memory_mb = memory_mb
        self.smp = smp

    def __repr__(self) -> str:
        return f"VMRunner(machine={self.machine!r}, tsc_khz={self.tsc_khz}, cache={self.cache_dir!r})"

    def qemu_command(self, rundir: str, shares: list[str]) -> list[str]:
        stamp = _stamp(self.cache_dir)
        if stamp is None:
            raise VMError(f"VM cache {self.cache_dir} not prepared: run python tests/vcan/vm.py prepare")
        append = "console=ttyS0 quiet panic=-1 reboot=t cryptomgr.notests rdinit=/init"
        if self.tsc_khz:
            append += f" tsc_early_khz={self.tsc_khz} tsc=reliable"
        dev = "virtio-9p-device" if self.machine == "microvm" else "virtio-9p-pci"
        cmd = [_qemu_binary(), "-M", self.machine, "-accel", "tcg", "-cpu", "max",
               "-smp", str(self.smp), "-m", str(self.memory_mb),
               "-nodefaults", "-no-user-config", "-display", "none", "-no-reboot",
               "-kernel", os.path.join(self.cache_dir, stamp["vmlinux"]),
               "-initrd", os.path.join(self.cache_dir, stamp["initramfs"]),
               "-append", append,
               "-fsdev", "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap",
               "-device", f"{dev},fsdev=hostroot,mount_tag=hostroot",
               "-fsdev", f"local,id=run,path={rundir},security_model=none,multidevs=remap",
               "-device", f"{dev},fsdev=run,mount_tag=run"]
        for i, share in enumerate(shares):
            cmd += ["-fsdev", f"local,id=share{i},path={share},security_model=none,multidevs=remap",
                    "-device", f"{dev},fsdev=share{i},mount_tag=share{i}"]
        cmd += ["-serial", f"file:{os.path.join(rundir, 'console.log')}"]
        return cmd

    def run(self, command: list[str] | str, *, cwd: str | os.PathLike | None = None,
            timeout: float = 120.0, env: dict[str, str] | None = None,
            writable: list[str | os.PathLike] = ()) -> RunResult:
        """Run ``command`` in a fresh VM with vcan0 up.

        ``cwd`` (default: the current folder) and every path are host paths:
        the guest sees the host's root file system, read-only, under a tmpfs
        overlay -- writes go to the overlay and are lost, except in the
        folders named in ``writable`` (mounted read-write at the same path).
        ``env`` (default ``os.environ``) is the command's whole environment;
        /usr/sbin, /sbin and a fallback ``ip`` (busybox) are appended to PATH.
        A str command runs with ``/bin/sh -c``; a list is executed directly.
        ``timeout`` covers boot, command and power-off; when it expires qemu is
        killed and :class:`RunTimeout` raised with the console tail.
        """
        cwd = os.path.abspath(os.fspath(cwd) if cwd is not None else os.getcwd())
        if not os.path.isdir(cwd):
            raise FileNotFoundError(errno.ENOENT, "cwd is not a folder", cwd)
        shares = [os.path.abspath(os.fspath(p)) for p in writable]
        for share in shares:
            if not os.path.isdir(share) or any(c in share for c in " \t\n,\"'\\$"):
                raise ValueError(f"writable folder must exist and have a plain path: {share!r}")
        keep = os.environ.get("DCDIAG_VCAN_DEBUG") == "1"
        rundir = tempfile.mkdtemp(prefix="dcdiag-vcan-run-")
        if any(c in rundir for c in " \t\n,\"'\\$"):
            raise VMError(f"temporary folder path {rundir!r} is not plain (check TMPDIR)")
        try:
            with open(os.path.join(rundir, "init.conf"), "w") as f:
                f.write(f"RUN_PATH={shlex.quote(rundir)}\n"
                        f"SHARES={shlex.quote(' '.join(shares))}\n"
                        f"CLOCK={int(time.time())}\n")
            with open(os.path.join(rundir, "cmd.sh"), "w") as f:
                f.write(_cmd_script(command, cwd, _guest_env(env)))
            qemu = self.qemu_command(rundir, shares)
            t0 = time.monotonic()
            with open(os.path.join(rundir, "qemu.log"), "wb") as qlog:
                # coreutils timeout as a second belt, should this process die
                proc = subprocess.Popen(
                    ["timeout", "-k", "5", str(int(timeout) + 15), *qemu],
                    stdin=subprocess.DEVNULL, stdout=qlog, stderr=subprocess.STDOUT,
                    start_new_session=True)
                try:
                    qemu_rc = proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    self._kill(proc)
                    console = _read_text(os.path.join(rundir, "console.log"))
                    raise RunTimeout(
                        f"vcan VM: time-out after {timeout:g} s, qemu killed; command {command!r}\n"
                        f"--- console tail ---\n{_tail(console)}",
                        stdout=_read_text(os.path.join(rundir, "stdout")),
                        stderr=_read_text(os.path.join(rundir, "stderr")),
                        console=console) from None
                except BaseException:
                    self._kill(proc)
                    raise
            seconds = time.monotonic() - t0
            console = _read_text(os.path.join(rundir, "console.log"))
            rc_text = _read_text(os.path.join(rundir, "rc")).strip()
            if not rc_text:
                init_error = _read_text(os.path.join(rundir, "init-error")).strip()
                qemu_out = _read_text(os.path.join(rundir, "qemu.log")).strip()
                raise VMError(
                    "vcan VM stopped without running the command to its end "
                    f"(qemu exit code {qemu_rc}{'; ' + init_error if init_error else ''})\n"
                    + (f"--- qemu ---\n{_tail(qemu_out, 10)}\n" if qemu_out else "")
                    + f"--- console tail ---\n{_tail(console)}")
            result = RunResult(int(rc_text), _read_text(os.path.join(rundir, "stdout")),
                               _read_text(os.path.join(rundir, "stderr")))
            result.seconds = seconds
            result.console = console
            return result
        finally:
            if keep:
                _log(f"run folder kept: {rundir}")
            else:
                shutil.rmtree(rundir, ignore_errors=True)

    @staticmethod
    def _kill(proc: subprocess.Popen) -> None:
        # the process group we started (timeout + qemu), and nothing else
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            try:
                proc.wait(timeout=3)
                return
            except subprocess.TimeoutExpired:
                continue


class HostRunner:
    """Runs commands directly, for hosts that have SocketCAN and vcan0."""

    kind = "host"
    disposable = False      # vcan0 is the host's: do not take it down

    def run(self, command: list[str] | str, *, cwd: str | os.PathLike | None = None,
            timeout: float = 120.0, env: dict[str, str] | None = None,
            writable: list[str | os.PathLike] = ()) -> RunResult:
        t0 = time.monotonic()
        try:
            p = subprocess.run(command, shell=isinstance(command, str), cwd=cwd, env=env,
                               capture_output=True, timeout=timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as e:
            raise RunTimeout(f"time-out after {timeout:g} s; command {command!r}",
                             stdout=(e.stdout or b"").decode("utf-8", "replace"),
                             stderr=(e.stderr or b"").decode("utf-8", "replace")) from None
        result = RunResult(p.returncode, p.stdout.decode("utf-8", "replace"),
                           p.stderr.decode("utf-8", "replace"))
        result.seconds = time.monotonic() - t0
        return result


def runner(cache_dir: str | None = None, *, prefer_host: bool = True) -> VMRunner | HostRunner:
    """A HostRunner when the host has vcan0 (and prefer_host), else a VMRunner."""
    if prefer_host and host_socketcan()[0]:
        return HostRunner()
    return VMRunner(cache_dir)


def run(command: list[str] | str, *, cwd: str | os.PathLike | None = None,
        timeout: float = 120.0, env: dict[str, str] | None = None,
        writable: list[str | os.PathLike] = (), cache_dir: str | None = None) -> RunResult:
    """Boot a VM, run ``command`` with vcan0 up, return (exit_code, stdout, stderr)."""
    return VMRunner(cache_dir).run(command, cwd=cwd, timeout=timeout, env=env, writable=writable)


# --------------------------------------------------------------------------
# CLI


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vm.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=None, help="cache folder (default: %(default)s -> "
                    + default_cache_dir() + ")")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("prepare", help="install host packages, fetch the kernel, build the initramfs")
    p.add_argument("--force", action="store_true", help="rebuild even when prepared")
    p.add_argument("--no-install", action="store_true", help="never run apt-get install")
    sub.add_parser("status", help="tell whether real SocketCAN is available here")
    r = sub.add_parser("run", help="boot the VM and run a command with vcan0 up")
    r.add_argument("--cwd", default=None)
    r.add_argument("--timeout", type=float, default=120.0)
    r.add_argument("--machine", choices=("microvm", "pc"), default=None)
    r.add_argument("--writable", action="append", default=[], help="host folder the command may write")
    r.add_argument("--time", action="store_true", help="print the wall time to stderr")
    r.add_argument("command", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)

    if a.cmd == "prepare":
        try:
            t0 = time.monotonic()
            d = prepare(a.cache, install=not a.no_install, force=a.force)
        except PrepareError as e:
            print(f"prepare failed: {e}", file=sys.stderr)
            return 1
        print(f"prepared: {d} ({time.monotonic() - t0:.1f} s)")
        return 0
    if a.cmd == "status":
        mode, why = status(a.cache)
        print(f"{mode}: {why}")
        if mode in ("vm", "vm-unprepared"):
            print(f"runner: {VMRunner(a.cache)!r}")
        return 0 if mode != "unavailable" else 1
    command = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not command:
        ap.error("run: no command (python tests/vcan/vm.py run -- CMD ARG...)")
    try:
        res = VMRunner(a.cache, machine=a.machine).run(
            command[0] if len(command) == 1 else command,
            cwd=a.cwd, timeout=a.timeout, writable=a.writable)
    except RunTimeout as e:
        sys.stdout.write(e.stdout)
        sys.stderr.write(e.stderr)
        print(str(e), file=sys.stderr)
        return 124
    except VMError as e:
        print(str(e), file=sys.stderr)
        return 125
    sys.stdout.write(res.stdout)
    sys.stderr.write(res.stderr)
    if a.time:
        print(f"[dcdiag-vcan] {res.seconds:.2f} s", file=sys.stderr)
    return res.returncode


if __name__ == "__main__":
    sys.exit(main())
