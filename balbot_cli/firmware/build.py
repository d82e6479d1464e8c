"""Build the exported Arduino sketch as the Arduino IDE builds it for a 32U4 board.

The recipe is that of the Arduino AVR core's ``platform.txt`` (core 1.8.x) and the Leonardo's
``boards.txt`` entry: every source compiled with ``-Os -ffunction-sections -fdata-sections
-flto`` (C++ also ``-fpermissive -fno-exceptions -fno-threadsafe-statics``), the core put in an
archive ``core.a`` with ``avr-gcc-ar``, linked with ``-Os -flto -fuse-linker-plugin
-Wl,--gc-sections``, then ``avr-objcopy -O ihex -R .eeprom``: the file avrdude flashes.  The
sketch ``Balance.ino`` becomes a ``.cpp`` with ``#include <Arduino.h>`` first, as the IDE does.
The toolchain is Debian's (``gcc-avr``, ``avr-libc``, ``arduino-core-avr``); :func:`missing`
names what is not installed.

Library code: it runs the compilers in a folder the caller gives and returns paths and
sizes; it prints nothing.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from ..errors import BalbotError

__all__ = ["ARDUINO_AVR", "LEONARDO", "FLASH_32U4", "RAM_32U4", "BuildError", "Firmware",
           "missing", "build_core", "build_sketch", "hex_to_bin", "symbols"]

#: Debian's arduino-core-avr (the Arduino AVR core 1.8.x)
ARDUINO_AVR = Path("/usr/share/arduino/hardware/arduino/avr")
#: the Leonardo's build flags (boards.txt: mcu, f_cpu, board, USB ids and product)
LEONARDO = ("-mmcu=atmega32u4", "-DF_CPU=16000000L", "-DARDUINO=10807",
            "-DARDUINO_AVR_LEONARDO", "-DARDUINO_ARCH_AVR", "-DUSB_VID=0x2341",
            "-DUSB_PID=0x8036", '-DUSB_MANUFACTURER="Unknown"',
            '-DUSB_PRODUCT="Arduino Leonardo"')
#: platform.txt's compiler.c.flags / compiler.cpp.flags (without -g and -MMD)
IDE_C = ("-c", "-Os", "-std=gnu11", "-ffunction-sections", "-fdata-sections", "-flto",
         "-fno-fat-lto-objects")
IDE_CXX = ("-c", "-Os", "-std=gnu++11", "-fpermissive", "-fno-exceptions",
           "-ffunction-sections", "-fdata-sections", "-fno-threadsafe-statics",
           "-Wno-error=narrowing", "-flto")
IDE_S = ("-c", "-x", "assembler-with-cpp", "-flto")
IDE_LINK = ("-Os", "-flto", "-fuse-linker-plugin", "-Wl,--gc-sections")
#: flash left by the Caterina bootloader (4 KiB of 32 KiB) and the RAM of the ATmega32U4
FLASH_32U4 = 28672
RAM_32U4 = 2560
TOOLS = ("avr-gcc", "avr-g++", "avr-gcc-ar", "avr-objcopy", "avr-size", "avr-nm")


class BuildError(BalbotError):
    """A compiler step failed: the command and its message."""


@dataclass(frozen=True)
class Firmware:
    """A built sketch: the ELF, the Intel HEX that is flashed, the flash image as bytes
    (address 0 up), its SHA-256, and avr-size's flash (.text + .data) and RAM (.data +
    .bss) in bytes."""

    elf: Path
    hex: Path
    image: bytes
    sha256: str
    flash: int
    ram: int


def missing() -> list[str]:
    """What the build needs and this machine lacks (tool names, the core's folder)."""
    out = [t for t in TOOLS if shutil.which(t) is None]
    if not (ARDUINO_AVR / "cores" / "arduino" / "Arduino.h").is_file():
        out.append(f"the Arduino AVR core ({ARDUINO_AVR}, Debian arduino-core-avr)")
    return out


def _run(cmd: list[str], cwd: Path) -> str:
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        msg = (done.stderr or done.stdout).strip().splitlines()
        raise BuildError(f"{cmd[0]} failed: {' '.join(msg[-6:])}")
    return done.stdout


def _includes(core: Path) -> list[str]:
    return [f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
            f"-I{core / 'libraries' / 'Wire' / 'src'}"]


def build_core(build: Path, core: Path = ARDUINO_AVR) -> Path:
    """The core and the Wire library compiled as the IDE does, in the archive ``core.a``."""
    inc = _includes(core)
    src_dir = core / "cores" / "arduino"
    sources = (sorted(src_dir.glob("*.c")) + sorted(src_dir.glob("*.cpp"))
               + sorted(src_dir.glob("*.S"))
               + [core / "libraries" / "Wire" / "src" / "Wire.cpp",
                  core / "libraries" / "Wire" / "src" / "utility" / "twi.c"])
    build.mkdir(parents=True, exist_ok=True)
    objs = []
    for i, src in enumerate(sources):
        obj = build / f"core{i}_{src.stem}.o"
        if src.suffix == ".c":
            cmd = ["avr-gcc", *IDE_C, *LEONARDO, *inc]
        elif src.suffix == ".S":
            cmd = ["avr-gcc", *IDE_S, *LEONARDO, *inc]
        else:  # Debian's avr-gcc 5.4 gives C++ no DECIMAL_DIG (core 1.8.7 wants gcc 7)
            cmd = ["avr-g++", *IDE_CXX, *LEONARDO, "-DDECIMAL_DIG=__DECIMAL_DIG__", *inc]
        _run([*cmd, str(src), "-o", str(obj)], build)
        objs.append(obj)
    archive = build / "core.a"
    archive.unlink(missing_ok=True)
    _run(["avr-gcc-ar", "rcs", str(archive), *map(str, objs)], build)
    return archive


def hex_to_bin(text: str) -> bytes:
    """The bytes of an Intel HEX file (record types 00 data, 01 end; 02/04 extended
    addresses), from address 0 up to the last byte, gaps filled with 0xFF (erased flash).

    Raises
    ------
    BuildError
        A record that is not Intel HEX or whose checksum is wrong.
    """
    mem: dict[int, int] = {}
    base = 0
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        try:
            if not line.startswith(":"):
                raise ValueError
            rec = bytes.fromhex(line[1:])
        except ValueError:
            raise BuildError(f"line {n}: not an Intel HEX record") from None
        if len(rec) < 5 or len(rec) != rec[0] + 5 or sum(rec) & 0xFF:
            raise BuildError(f"line {n}: bad Intel HEX record (length or checksum)")
        count, addr, kind, data = rec[0], rec[1] << 8 | rec[2], rec[3], rec[4:4 + rec[0]]
        if kind == 0:
            for i in range(count):
                mem[base + addr + i] = data[i]
        elif kind == 1:
            break
        elif kind == 2:
            base = (data[0] << 8 | data[1]) << 4
        elif kind == 4:
            base = (data[0] << 8 | data[1]) << 16
    if not mem:
        return b""
    image = bytearray(b"\xff" * (max(mem) + 1))
    for a, v in mem.items():
        image[a] = v
    return bytes(image)


def build_sketch(lib: Path, build: Path, core_archive: Path, *, core: Path = ARDUINO_AVR,
                 defines: tuple[str, ...] = ()) -> Firmware:
    """Build ``lib`` (an ``--layout arduino`` export: ``src/`` and
    ``examples/Balance/Balance.ino``) against ``core_archive`` (:func:`build_core`) as the IDE
    does; ``defines``: extra ``-D`` flags for the sketch's own compilation unit (none for
    the image a user flashes)."""
    inc = [*_includes(core), f"-I{lib / 'src'}", f"-I{lib / 'examples' / 'Balance'}"]
    build.mkdir(parents=True, exist_ok=True)
    ino = lib / "examples" / "Balance" / "Balance.ino"
    (build / "Balance.ino.cpp").write_text('#include <Arduino.h>\n#line 1 "Balance.ino"\n'
                                           + ino.read_text())
    objs = [build / "sketch.o"]
    _run(["avr-g++", *IDE_CXX, *LEONARDO, "-Wall", "-Wextra", *defines, *inc,
          "Balance.ino.cpp", "-o", "sketch.o"], build)
    for src in sorted((lib / "src").glob("*.c")):
        obj = build / f"lib_{src.stem}.o"
        _run(["avr-gcc", *IDE_C, *LEONARDO, "-Wall", "-Wextra", *inc, str(src), "-o",
              str(obj)], build)
        objs.append(obj)
    elf = build / "Balance.ino.elf"
    _run(["avr-gcc", *IDE_LINK, "-mmcu=atmega32u4", "-o", str(elf), *map(str, objs),
          str(core_archive), f"-L{build}", "-lm"], build)
    hexfile = build / "Balance.ino.hex"
    _run(["avr-objcopy", "-O", "ihex", "-R", ".eeprom", str(elf), str(hexfile)], build)
    text, data, bss = (int(v) for v in _run(["avr-size", str(elf)], build)
                       .splitlines()[1].split()[:3])
    image = hex_to_bin(hexfile.read_text())
    return Firmware(elf=elf, hex=hexfile, image=image,
                    sha256=hashlib.sha256(image).hexdigest(), flash=text + data,
                    ram=data + bss)


def symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """The ELF's data symbols: ``{name: (data-space address, size in bytes)}`` (avr-nm's
    addresses less the 0x800000 it adds to RAM)."""
    out: dict[str, tuple[int, int]] = {}
    for line in _run(["avr-nm", "-S", str(elf)], elf.parent).splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "bBdD":
            addr = int(parts[0], 16)
            if addr >= 0x800000:
                out[parts[3]] = (addr - 0x800000, int(parts[1], 16))
    return out
