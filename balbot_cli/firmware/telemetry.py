"""Decode the firmware's telemetry frames (``balbot_telemetry.h``) and tabulate them as CSV.

The frame (the header's comment is the reference; :data:`SAMPLE_FIELDS` and
:data:`INFO_FIELDS` are the one table the decoder reads):

========  ======================================================================
bytes     content
========  ======================================================================
0, 1      sync ``0xA5 0x5A``
2         type: :data:`SAMPLE` (``0x01``) or :data:`INFO` (``0x02``)
3         payload length ``n``: 35 (sample) or 26 (info)
4..3+n    payload, little-endian, packed (no padding)
4+n, 5+n  CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, :func:`binascii.crc_hqx`) of
          bytes 2..3+n, low byte first
========  ======================================================================

A sample frame holds one control step (counts, raw IMU codes, duties, bus voltage, the
sketch's life-cycle state, the controller's mode and fault bits, overruns, cycles); an
info frame, sent at start and once a second, holds the sample period and the scales
(duty full scale, accelerometer and gyroscope LSBs, wheel angle per count, design id),
so that a log converts to SI units without the design file.

:class:`TelemetryDecoder` takes bytes as they arrive and resynchronises after garbage or a
corrupted frame: a header whose type or length does not match is a dropped byte, a frame
whose CRC fails is counted and the search resumes one byte after its sync.  Every byte
read is in exactly one of: a good frame, ``dropped_bytes``, or (at the end) the pending
incomplete frame (``truncated_bytes``, also dropped).

Pure: nothing here reads a port, prints or writes a file (``balbot log`` does).
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

__all__ = [
    "SYNC", "SAMPLE", "INFO", "SAMPLE_FIELDS", "INFO_FIELDS", "SAMPLE_PAYLOAD",
    "INFO_PAYLOAD", "MAX_FRAME", "LIFE_STATES", "CSV_COLUMNS", "SampleFrame", "InfoFrame",
    "Frame", "DecodeStats", "TelemetryDecoder", "TelemetryLog", "decode_stream", "decode_log",
    "to_csv", "crc16", "COMMAND", "COMMAND_PAYLOAD", "command_frame",
]

SYNC = b"\xa5\x5a"
SAMPLE = 0x01
INFO = 0x02

#: (name, struct code) of the sample payload in order; ``3h`` is a 3-element array
SAMPLE_FIELDS: tuple[tuple[str, str], ...] = (
    ("seq", "H"), ("life", "B"), ("mode", "B"), ("fault", "B"),
    ("enc_left", "i"), ("enc_right", "i"),
    ("acc_raw", "3h"), ("gyro_raw", "3h"),
    ("duty_l", "h"), ("duty_r", "h"),
    ("v_bus_mv", "H"), ("overruns", "H"), ("cycles", "H"),
)
#: (name, struct code) of the info payload in order
INFO_FIELDS: tuple[tuple[str, str], ...] = (
    ("ts_us", "I"), ("pwm_max", "H"), ("acc_lsb", "f"), ("gyro_lsb", "f"),
    ("rad_per_count", "f"), ("design_id", "8s"),
)

_SAMPLE_STRUCT = struct.Struct("<" + "".join(code for _, code in SAMPLE_FIELDS))
_INFO_STRUCT = struct.Struct("<" + "".join(code for _, code in INFO_FIELDS))
SAMPLE_PAYLOAD = _SAMPLE_STRUCT.size  # 35
INFO_PAYLOAD = _INFO_STRUCT.size      # 26
_OVERHEAD = 6                         # sync 2, type, length, CRC 2
MAX_FRAME = max(SAMPLE_PAYLOAD, INFO_PAYLOAD) + _OVERHEAD  # 41
_PAYLOAD = {SAMPLE: SAMPLE_PAYLOAD, INFO: INFO_PAYLOAD}

#: the sketch's life-cycle states (``BALBOT_LIFE_*``, by value)
LIFE_STATES = ("disarmed", "calibrating", "waiting", "balancing", "fallen", "low-battery",
               "imu-fault")
#: the command frame the sketch reads (Balance.ino ``poll_commands``): type and payload size
COMMAND = 0x10
COMMAND_PAYLOAD = 17


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


def command_frame(x_cmd: float = 0.0, v_cmd: float = 0.0, psi_cmd: float = 0.0,
                  yaw_rate_cmd: float = 0.0, arm: int = 2) -> bytes:
    """A command frame for the sketch's serial port, in the telemetry framing (:data:`SYNC`,
    type :data:`COMMAND`, length 17, payload, :func:`crc16` over type, length and payload,
    low byte first); payload ``x_cmd`` [m], ``v_cmd`` [m/s], ``psi_cmd`` [rad],
    ``yaw_rate_cmd`` [rad/s] as little-endian float32 (the controller limits and ramps
    them), ``arm`` (0 disarm, 1 arm, 2 unchanged)."""
    body = bytes([COMMAND, COMMAND_PAYLOAD]) + struct.pack(
        "<ffffB", x_cmd, v_cmd, psi_cmd, yaw_rate_cmd, arm)
    return SYNC + body + struct.pack("<H", crc16(body))


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class SampleFrame:
    """One control step as the sketch sent it (raw codes; see ``balbot_telemetry.h``)."""

    seq: int
    life: int
    mode: int
    fault: int
    enc_left: int
    enc_right: int
    acc_raw: tuple[int, int, int]
    gyro_raw: tuple[int, int, int]
    duty_l: int
    duty_r: int
    v_bus_mv: int
    overruns: int
    cycles: int


@dataclass(frozen=True)
class InfoFrame:
    """The scales of the sample frames that follow it."""

    ts_us: int
    pwm_max: int
    acc_lsb: float        # [m/s^2 per LSB] (a float32 value)
    gyro_lsb: float       # [rad/s per LSB]
    rad_per_count: float  # wheel angle per encoder count [rad]
    design_id: bytes      # first 8 bytes of the design SHA-256

    @property
    def ts(self) -> float:
        """Sample period [s]."""
        return self.ts_us * 1e-6


Frame = SampleFrame | InfoFrame


def _sample(payload: bytes) -> SampleFrame:
    v = _SAMPLE_STRUCT.unpack(payload)
    values: dict[str, object] = {}
    i = 0
    for name, code in SAMPLE_FIELDS:
        n = int(code[:-1]) if len(code) > 1 else 1
        values[name] = tuple(v[i:i + n]) if n > 1 else v[i]
        i += n
    return SampleFrame(**values)  # type: ignore[arg-type]


def _info(payload: bytes) -> InfoFrame:
    return InfoFrame(*_INFO_STRUCT.unpack(payload))


# --------------------------------------------------------------------------- decoding
@dataclass(frozen=True)
class DecodeStats:
    """What a decoder saw.  ``dropped_bytes`` counts every byte outside a good frame,
    ``truncated_bytes`` included (an incomplete frame at the end of the data)."""

    bytes: int = 0
    samples: int = 0
    infos: int = 0
    crc_errors: int = 0        # frames with a valid header whose CRC failed
    dropped_bytes: int = 0     # bytes in no good frame (garbage, bad frames, the tail)
    seq_gaps: int = 0          # sample frames whose seq is not the previous one's + 1
    lost_samples: int = 0      # samples missing in those gaps (seq unwrapped)
    truncated_bytes: int = 0   # the incomplete frame at the end

    @property
    def frames(self) -> int:
        return self.samples + self.infos


@dataclass
class TelemetryDecoder:
    """Incremental decoder: :meth:`feed` bytes as they arrive, :meth:`finish` at the end."""

    _buf: bytearray = field(default_factory=bytearray)
    _stats: DecodeStats = field(default_factory=DecodeStats)
    _frames: list[Frame] = field(default_factory=list)
    _last_seq: int | None = None
    _done: bool = False

    @property
    def stats(self) -> DecodeStats:
        """The counts so far (the pending bytes are not yet counted as dropped)."""
        return self._stats

    def feed(self, data: bytes) -> list[Frame]:
        """Decode ``data`` after what came before; returns the frames it completed."""
        if self._done:
            raise ValueError("the decoder has finished")
        self._buf += data
        s = self._stats
        counts = {"bytes": s.bytes + len(data), "samples": s.samples, "infos": s.infos,
                  "crc_errors": s.crc_errors, "dropped_bytes": s.dropped_bytes,
                  "seq_gaps": s.seq_gaps, "lost_samples": s.lost_samples}
        out: list[Frame] = []
        buf, i = self._buf, 0
        while True:
            j = buf.find(SYNC, i)
            if j < 0:  # keep a last byte that may start a sync
                keep = len(buf) - 1 if buf[-1:] == SYNC[:1] else len(buf)
                counts["dropped_bytes"] += max(keep - i, 0)
                i = max(keep, i)
                break
            counts["dropped_bytes"] += j - i
            i = j
            if len(buf) - j < 4:
                break
            kind, length = buf[j + 2], buf[j + 3]
            if _PAYLOAD.get(kind) != length:  # not a frame header: resync one byte on
                counts["dropped_bytes"] += 1
                i = j + 1
                continue
            end = j + 4 + length + 2
            if len(buf) < end:
                break
            body = bytes(buf[j + 2:j + 4 + length])
            if crc16(body) != buf[end - 2] | buf[end - 1] << 8:
                counts["crc_errors"] += 1
                counts["dropped_bytes"] += 1
                i = j + 1
                continue
            frame: Frame
            if kind == SAMPLE:
                frame = _sample(body[2:])
                counts["samples"] += 1
                if self._last_seq is not None:
                    step = (frame.seq - self._last_seq) & 0xFFFF
                    if step != 1:
                        counts["seq_gaps"] += 1
                        counts["lost_samples"] += (step - 1) & 0xFFFF
                self._last_seq = frame.seq
            else:
                frame = _info(body[2:])
                counts["infos"] += 1
            out.append(frame)
            i = end
        del buf[:i]
        self._stats = DecodeStats(**counts)
        self._frames += out
        return out

    def finish(self) -> TelemetryLog:
        """End of data: the pending bytes count as truncated (and dropped)."""
        if not self._done:
            tail = len(self._buf)
            self._stats = replace(self._stats, truncated_bytes=tail,
                                  dropped_bytes=self._stats.dropped_bytes + tail)
            self._buf.clear()
            self._done = True
        return TelemetryLog(frames=tuple(self._frames), stats=self._stats)


def decode_stream(data: bytes) -> tuple[list[Frame], DecodeStats]:
    """Every good frame of ``data`` in order, and the decoder's counts."""
    decoder = TelemetryDecoder()
    decoder.feed(data)
    log = decoder.finish()
    return list(log.frames), log.stats


# --------------------------------------------------------------------------- CSV
#: the CSV's columns, ``name [unit]`` (counts and codes have no unit)
CSV_COLUMNS = (
    "time [s]", "voltage_left [V]", "voltage_right [V]", "counts_left", "counts_right",
    "wheel_left [rad]", "wheel_right [rad]",
    "acc_x [m/s^2]", "acc_y [m/s^2]", "acc_z [m/s^2]",
    "gyro_x [rad/s]", "gyro_y [rad/s]", "gyro_z [rad/s]", "v_bus [V]",
    "duty_left", "duty_right", "life", "mode", "fault", "overruns", "cycles", "seq",
)


def _g(x: float) -> str:
    """7 significant digits (the scales are float32): the same text on every machine."""
    return format(x, ".7g")


def _row(f: SampleFrame, info: InfoFrame | None, time: float) -> list[str]:
    counts = [str(f.enc_left), str(f.enc_right)]
    codes = [str(f.duty_l), str(f.duty_r), str(f.life), str(f.mode), str(f.fault),
             str(f.overruns), str(f.cycles), str(f.seq)]
    v_bus = f.v_bus_mv / 1000.0
    bus = f"{v_bus:.3f}" if f.v_bus_mv else ""
    if info is None:
        return ["", "", "", *counts, *[""] * 8, bus, *codes]
    volts = ([_g(f.duty_l / info.pwm_max * v_bus), _g(f.duty_r / info.pwm_max * v_bus)]
             if f.v_bus_mv and info.pwm_max else ["", ""])
    return [f"{time:.6f}", *volts, *counts,
            _g(f.enc_left * info.rad_per_count), _g(f.enc_right * info.rad_per_count),
            *(_g(a * info.acc_lsb) for a in f.acc_raw),
            *(_g(g * info.gyro_lsb) for g in f.gyro_raw), bus, *codes]


def _rows(frames: Sequence[Frame]) -> Iterable[list[str]]:
    info = next((f for f in frames if isinstance(f, InfoFrame)), None)
    last_seq: int | None = None
    time = 0.0
    for f in frames:
        if isinstance(f, InfoFrame):
            info = f
            continue
        if last_seq is not None and info is not None:
            time += ((f.seq - last_seq) & 0xFFFF) * info.ts
        last_seq = f.seq
        yield _row(f, info, time)


def to_csv(frames: Sequence[Frame]) -> str:
    """One row per sample frame, the columns :data:`CSV_COLUMNS`; deterministic text.

    ``time`` is the sequence number unwrapped (16-bit, a gap counts its missing samples)
    times the sample period, 0 at the first sample.  The scales come from the latest info
    frame; the samples before the first info frame use the first one.  Without any info
    frame the SI columns are empty (the counts and codes are still there).  ``v_bus`` and
    the two voltages (``duty / pwm_max * v_bus``) are empty where the sketch did not measure
    the bus (``v_bus_mv`` = 0).
    """
    lines = [",".join(CSV_COLUMNS)]
    lines += [",".join(row) for row in _rows(frames)]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class TelemetryLog:
    """A decoded capture: its frames in order and the decoder's counts."""

    frames: tuple[Frame, ...]
    stats: DecodeStats

    @property
    def samples(self) -> tuple[SampleFrame, ...]:
        return tuple(f for f in self.frames if isinstance(f, SampleFrame))

    @property
    def info(self) -> InfoFrame | None:
        """The latest info frame (None: the log has none, its SI columns are empty)."""
        return next((f for f in reversed(self.frames) if isinstance(f, InfoFrame)), None)

    @property
    def unmeasured_v_bus(self) -> int:
        """Sample frames without a bus voltage (their voltage columns are empty)."""
        return sum(1 for f in self.samples if f.v_bus_mv == 0)

    def csv(self) -> str:
        """:func:`to_csv` of the frames."""
        return to_csv(self.frames)


def decode_log(data: bytes) -> TelemetryLog:
    """A whole capture (``balbot log --raw``'s file) decoded."""
    decoder = TelemetryDecoder()
    decoder.feed(data)
    return decoder.finish()
