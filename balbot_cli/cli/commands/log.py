"""`balbot log`: record the firmware's telemetry from a serial port, or decode a capture."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from ... import fileio
from ...errors import BalbotError, OptionError
from ..common import OutOpt, check_output, emit, say_written, write_atomic

if TYPE_CHECKING:
    from ...firmware.telemetry import DecodeStats, TelemetryLog

#: largest --replay capture [bytes]: 9 hours at 200 samples a second
MAX_CAPTURE_BYTES = 256 << 20
#: the read timeout: how often the loop looks at the clock and the progress line [s]
_POLL = 0.05
_PROGRESS_EVERY = 0.5


def log_cmd(
    port: Annotated[Optional[str], typer.Argument(
        metavar="[PORT]", help="Serial port of the robot to record from (/dev/ttyACM0,"
        " COM3): the sketch's telemetry frames.", show_default=False)] = None,
    output: OutOpt = None,
    replay: Annotated[Optional[Path], typer.Option(
        "--replay", metavar="FILE", help="Decode a raw capture (written by --raw) instead of"
        " recording.", show_default=False)] = None,
    baud: Annotated[Optional[int], typer.Option(
        "--baud", metavar="BAUD", help="Baud rate of PORT (a USB CDC port ignores it)"
        "  [default: 1000000, the sketch's BALBOT_SERIAL_BAUD]", show_default=False)] = None,
    duration: Annotated[Optional[float], typer.Option(
        "--duration", metavar="SECONDS", help="Stop after this many seconds (> 0); default:"
        " at Ctrl-C.", show_default=False)] = None,
    raw: Annotated[Optional[Path], typer.Option(
        "--raw", metavar="FILE", help="Also write the bytes received, as received (for"
        " --replay).", show_default=False)] = None,
) -> None:
    """Record the robot's telemetry to CSV (SI units), or decode a raw capture.

    Records PORT until Ctrl-C or --duration, with a progress line (frames, CRC errors),
    then writes one CSV row per sample: time [s], motor voltages [V], encoder counts, wheel
    angles [rad], accelerometer [m/s^2] and gyroscope [rad/s] on the sensor axes, bus
    voltage [V], and the raw codes (duties, life-cycle state, mode, fault bits, overruns,
    cycles, seq).  The scales come from the info frames the sketch sends once a second; the
    voltage columns are empty where the sketch does not measure the bus."""
    if (port is None) == (replay is None):
        raise OptionError("PORT/--replay", "give a serial PORT to record from or --replay"
                          " FILE to decode, not both" if port is not None else
                          "give a serial PORT to record from or --replay FILE to decode")
    if replay is not None:
        for option, value in (("--duration", duration), ("--baud", baud), ("--raw", raw)):
            if value is not None:
                raise OptionError(option, "only when recording from a PORT (not with"
                                  " --replay)")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise OptionError("--duration", f"expected a number of seconds > 0, got {duration:g}")
    if baud is not None and baud <= 0:
        raise OptionError("--baud", f"expected a baud rate > 0, got {baud}")
    inputs = {"--replay": replay, "PORT": port}
    if raw is not None:
        fileio.check_output_file(raw, option="--raw", inputs=inputs)
        if output is not None and os.path.realpath(raw) == os.path.realpath(output):
            raise OptionError("--raw", "is the same file as -o; give another file")
    check_output(output, inputs)

    if replay is not None:
        data = fileio.read_input(
            replay, fail=lambda why: OptionError("--replay", f"{str(replay)!r} {why}"),
            expected="a capture written by `balbot log --raw`", limit=MAX_CAPTURE_BYTES).data
        from ... import api

        log = api.decode_log(data)
        if log.stats.frames == 0:
            raise OptionError("--replay", f"{str(replay)!r} holds no telemetry frame"
                              f" ({len(data)} bytes): not a capture of `balbot log --raw`")
    else:
        assert port is not None
        log, received = _record(port, 1_000_000 if baud is None else baud, duration)
        if raw is not None:
            say_written(raw, write_atomic(raw, received, option="--raw", inputs=inputs))
    _summary(log.stats)
    _warnings(log, port)
    emit(log.csv(), output, inputs)


def _record(port: str, baud: int, duration: float | None) -> tuple[TelemetryLog, bytes]:
    """Read ``port`` until Ctrl-C, ``duration`` or the port closing; the decoded log and the
    bytes as received."""
    try:
        import serial  # type: ignore[import-untyped]  # no stubs (types-pyserial)
    except ImportError:  # pragma: no cover - a dependency of balbot
        raise BalbotError("recording needs pyserial: pip install pyserial") from None
    from ... import api

    decoder = api.log_decoder()
    try:
        ser = serial.Serial(port, baudrate=baud, timeout=_POLL)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise OptionError("PORT", f"cannot open {port!r}: {_one_line(exc)}") from None
    received = bytearray()
    tty = sys.stderr.isatty()
    start = shown = time.monotonic()
    try:
        while duration is None or time.monotonic() - start < duration:
            try:
                chunk = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError) as exc:
                typer.echo(f"\nbalbot: warning: {port}: {_one_line(exc)}; stopped recording"
                           if tty else f"balbot: warning: {port}: {_one_line(exc)};"
                           " stopped recording", err=True)
                break
            if chunk:
                received += chunk
                decoder.feed(chunk)
            now = time.monotonic()
            if tty and now - shown >= _PROGRESS_EVERY:
                shown = now
                typer.echo(f"\r{_progress(decoder.stats, now - start)}", err=True, nl=False)
    except KeyboardInterrupt:
        pass
    finally:
        ser.close()
    if tty:
        typer.echo("", err=True)
    return decoder.finish(), bytes(received)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _progress(s: DecodeStats, elapsed: float) -> str:
    return (f"balbot: log: {elapsed:6.1f} s, {s.frames} frames, {s.crc_errors} CRC errors,"
            f" {s.dropped_bytes} bytes dropped")


def _summary(s: DecodeStats) -> None:
    typer.echo(f"balbot: log: {s.samples} samples, {s.infos} info frames, {s.bytes} bytes;"
               f" {s.crc_errors} CRC errors, {s.dropped_bytes} bytes dropped, {s.lost_samples}"
               f" samples lost in {s.seq_gaps} sequence gaps", err=True)


def _warnings(log: TelemetryLog, port: str | None) -> None:
    if log.stats.frames == 0 and port is not None:
        typer.echo(f"balbot: warning: no telemetry frame from {port} ({log.stats.bytes} bytes"
                   " read): check the port, the baud rate and that the sketch sends"
                   " telemetry", err=True)
        return
    if log.samples and log.info is None:
        typer.echo("balbot: warning: no info frame in the log: the time and SI columns are"
                   " empty (counts and codes only)", err=True)
    n = log.unmeasured_v_bus
    if n:
        typer.echo(f"balbot: warning: {n} of {len(log.samples)} samples without a bus voltage"
                   " (v_bus_mv = 0, not measured): their v_bus and voltage columns are empty",
                   err=True)
