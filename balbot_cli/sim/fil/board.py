"""The board around the simulated chip: the harness process (``harness.c`` on libsimavr).

:func:`build_harness` compiles ``harness.c`` (shipped with the package) with the host's C
compiler against Debian's libsimavr; :class:`Board` starts it on a flash image and speaks its
binary protocol (the harness's header comment): IMU registers, the ADC input, the encoder
counts to reach, and runs to a cycle, each run answered by a :class:`RunReport`.

Library code: it raises :class:`~balbot_cli.errors.BalbotError` subclasses, prints nothing.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import struct
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ...errors import BalbotError

__all__ = ["F_CPU", "HarnessError", "RunReport", "Board", "build_harness", "harness_missing",
           "CPU_STATES"]

F_CPU = 16_000_000
#: simavr's cpu states (sim_avr.h, enum cpu_*)
CPU_STATES = {0: "limbo", 1: "stopped", 2: "running", 3: "sleeping", 4: "step",
              5: "step-done", 6: "done", 7: "crashed"}
_HEAD = struct.Struct("<QBIddHHHBBIQ")  # the fixed part of the run reply
SIMAVR_HEADER = Path("/usr/include/simavr/sim_avr.h")


class HarnessError(BalbotError):
    """The harness could not be built or stopped answering."""


def harness_missing() -> list[str]:
    """What building the harness needs and this machine lacks."""
    out = [] if (shutil.which("cc") or shutil.which("gcc")) else ["a C compiler (cc)"]
    if not SIMAVR_HEADER.is_file():
        out.append("libsimavr's headers (Debian libsimavr-dev)")
    return out


def build_harness(folder: Path) -> Path:
    """``harness.c`` compiled into ``folder`` (named by its source's hash, so a folder may be
    shared by runs); the executable's path."""
    src = resources.files("balbot_cli.sim.fil").joinpath("harness.c").read_bytes()
    tag = hashlib.sha256(src).hexdigest()[:12]
    exe = folder / f"balbot-fil-harness-{tag}"
    if exe.is_file():
        return exe
    folder.mkdir(parents=True, exist_ok=True)
    c_file = folder / f"harness-{tag}.c"
    c_file.write_bytes(src)
    cc = shutil.which("cc") or shutil.which("gcc") or "cc"
    tmp = folder / f".{exe.name}.{os.getpid()}"
    done = subprocess.run([cc, "-O2", "-std=gnu99", "-o", str(tmp), str(c_file), "-lsimavr"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise HarnessError("the firmware-in-the-loop harness did not compile: "
                           + " ".join(done.stderr.strip().splitlines()[-4:]))
    os.replace(tmp, exe)
    return exe


@dataclass(frozen=True)
class RunReport:
    """What one run of the chip gave (the harness's 'G' reply).

    ``cycle``: the chip's cycle count at the end; ``state``: simavr's cpu state name;
    ``resets``: resets since start (watchdog); ``duty_right``, ``duty_left``: the signed
    duty fraction of each H-bridge input averaged over the run (-1..1, sampled once per PWM
    period); ``ocr1a``, ``ocr1b``, ``icr1``, ``portb``, ``ddrb``: registers at the end;
    ``ticks``: TIMER3_COMPA interrupts raised since start, ``last_tick``: the cycle of the
    last; ``uart``: the bytes USART1 sent during the run; ``imu_writes``: ``(register,
    value, cycle)`` written to the IMU during the run; ``watched``: the watched RAM bytes;
    ``twi_transfers``: completed transactions with the IMU since start, ``twi_cycles`` the
    cycles they kept the bus busy (START to STOP)."""

    cycle: int
    state: str
    resets: int
    duty_right: float
    duty_left: float
    ocr1a: int
    ocr1b: int
    icr1: int
    portb: int
    ddrb: int
    ticks: int
    last_tick: int
    uart: bytes
    imu_writes: tuple[tuple[int, int, int], ...]
    watched: tuple[int, ...]
    twi_transfers: int
    twi_cycles: int = 0


class Board:
    """The harness process running ``image`` (the flashed bytes) with the IMU at
    ``imu_address`` (7-bit).  Use as a context manager; every method raises
    :class:`HarnessError` if the harness died."""

    def __init__(self, harness: Path, image: bytes, imu_address: int, folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        self._image = folder / "flash.bin"
        self._image.write_bytes(image)
        r_cmd, w_cmd = os.pipe()
        r_rep, w_rep = os.pipe()
        self._err = open(folder / "harness.log", "wb")  # noqa: SIM115 (closed in close())
        self._proc = subprocess.Popen(
            [str(harness), str(self._image), hex(imu_address), str(r_cmd), str(w_rep)],
            pass_fds=(r_cmd, w_rep), stdin=subprocess.DEVNULL, stdout=self._err,
            stderr=self._err)
        os.close(r_cmd)
        os.close(w_rep)
        self._cmd = os.fdopen(w_cmd, "wb", buffering=0)
        self._rep = os.fdopen(r_rep, "rb", buffering=1 << 16)
        self._pending = bytearray()
        self.log_path = folder / "harness.log"

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        try:
            self._cmd.write(b"Q")
        except OSError:
            pass
        for f in (self._cmd, self._rep):
            try:
                f.close()
            except OSError:
                pass
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._err.close()

    # ---------------------------------------------------------------- commands
    def set_registers(self, reg: int, data: bytes) -> None:
        """IMU registers ``reg``.. = ``data`` (applied at the STOP of a read in progress)."""
        if not 0 < len(data) <= 128:
            raise ValueError("1 to 128 register bytes")
        self._pending += b"R" + bytes([reg & 0x7F, len(data)]) + bytes(data)

    def set_adc(self, channel: int, millivolts: float) -> None:
        mv = int(round(min(max(millivolts, 0.0), 65535.0)))
        self._pending += b"A" + struct.pack("<BH", channel, mv)

    def send_uart(self, data: bytes) -> None:
        """Bytes into USART1's receiver (simavr delivers them at the UART's baud rate)."""
        for i in range(0, len(data), 65535):
            part = data[i:i + 65535]
            self._pending += b"U" + struct.pack("<H", len(part)) + part

    def imu_present(self, present: bool) -> None:
        """False: the IMU stops answering its address (a loose connector); True: it answers."""
        self._pending += b"N" + bytes([1 if present else 0])

    def drive_pin(self, port: str, bit: int, level: int) -> None:
        """Drive an input pin from outside (``port`` "B", "E" or "F"): a button."""
        self._pending += b"I" + port.encode("ascii") + bytes([bit, 1 if level else 0])

    def set_encoders(self, left: int, right: int) -> None:
        """The counts the encoders reach by the end of the next run (edges spread evenly)."""
        self._pending += b"E" + struct.pack("<ii", left, right)

    def watch(self, addresses: list[int]) -> None:
        """RAM bytes (data-space addresses) reported after every run."""
        self._pending += b"P" + struct.pack(f"<B{len(addresses)}H", len(addresses), *addresses)

    def run_until(self, cycle: int) -> RunReport:
        self._pending += b"G" + struct.pack("<Q", cycle)
        try:
            self._cmd.write(bytes(self._pending))
        except OSError:
            raise HarnessError(self._died()) from None
        self._pending.clear()
        head = self._read(_HEAD.size)
        (cyc, state, resets, d_r, d_l, ocr1a, ocr1b, icr1, portb, ddrb, ticks,
         last_tick) = _HEAD.unpack(head)
        n_uart, = struct.unpack("<I", self._read(4))
        uart = self._read(n_uart)
        n_w, = struct.unpack("<I", self._read(4))
        raw = self._read(10 * n_w)
        writes = tuple(struct.unpack_from("<BBQ", raw, 10 * i) for i in range(n_w))
        n_watch, = struct.unpack("<I", self._read(4))
        watched = tuple(self._read(n_watch))
        twi, busy = struct.unpack("<IQ", self._read(12))
        return RunReport(cycle=cyc, state=CPU_STATES.get(state, str(state)), resets=resets,
                         duty_right=d_r, duty_left=d_l, ocr1a=ocr1a, ocr1b=ocr1b, icr1=icr1,
                         portb=portb, ddrb=ddrb, ticks=ticks, last_tick=last_tick,
                         uart=uart, imu_writes=writes, watched=watched, twi_transfers=twi,
                         twi_cycles=busy)

    def _read(self, n: int) -> bytes:
        b = self._rep.read(n) if n else b""
        if len(b) != n:
            raise HarnessError(self._died())
        return b

    def _died(self) -> str:
        self._proc.poll()
        tail = ""
        try:
            self._err.flush()
            tail = " ".join(self.log_path.read_text(errors="replace").split()[-20:])
        except OSError:
            pass
        return f"the simavr harness stopped (exit {self._proc.returncode}): {tail}"
