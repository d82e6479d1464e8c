"""What the firmware-in-the-loop tests share: the sketch of a preset built once as the IDE
builds it (for simavr's USART1), the harness, and a closed loop on them."""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path

from conftest import FIL_TOOLS, need

from balbot_cli.robot.params import load_params

ROOT = Path(__file__).resolve().parent.parent
BALBOA = ROOT / "params" / "balboa_32u4.toml"


def need_toolchain() -> None:
    """Skip (in CI: fail), naming what to install, when the firmware toolchain, the Arduino
    core or libsimavr is missing (conftest's ``need``)."""
    need(*FIL_TOOLS)


@dataclass
class Built:
    """A preset's exported sketch built for the board and ready to run in simavr."""

    params: object
    design: object
    filt: object
    files: dict
    firmware: object
    symbols: dict
    harness: Path
    work: Path

    @property
    def robot(self):
        return self.params.robot

    @property
    def ts(self) -> float:
        return float(self.design.design.Ts)

    def run(self, scenario, *, commands=(), events=(), watch=(), name="run"):
        """:func:`balbot_cli.sim.fil.loop.closed_loop` on a fresh board."""
        from balbot_cli.robot.yaw import yaw_model
        from balbot_cli.sim.fil.board import Board
        from balbot_cli.sim.fil.loop import closed_loop
        from balbot_cli.sim.simulate import sensor_model

        model = self.design.model
        with Board(self.harness, self.firmware.image, int(self.robot.imu.address),
                   self.work / name) as board:
            return closed_loop(board, robot=self.robot, plant=model.plant,
                               yaw_model=yaw_model(self.robot, model.bodies, model.plant),
                               sensors=sensor_model(self.robot, model.plant),
                               chip=str(self.robot.imu.chip), ts=self.ts,
                               symbols=self.symbols, scenario=scenario, commands=commands,
                               events=events, watch=watch)


def export_files(params, edit=None) -> tuple[object, object, dict]:
    """The design, the estimator and the ``--layout arduino`` files of ``params``."""
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.design.stages import loop_latency
    from balbot_cli.firmware.bundle import export_bundle
    from balbot_cli.firmware.layout import layout_files
    from balbot_cli.firmware.vectors import test_vectors, vectors_json

    dr, filt = resolve_controller(params)
    bundle = export_bundle(dr, filt, latency=loop_latency(dr, None))
    files = layout_files(bundle, vectors_json(test_vectors(dr, filt, bundle)), "arduino")
    return dr, filt, (edit(dict(files)) if edit else dict(files))


def build(work: Path, path: Path | None, edit=None, core: Path | None = None) -> Built:
    """Export ``path`` (None: the lab robot), build it for simavr's USART1, and the harness."""
    from balbot_cli.firmware.build import symbols
    from balbot_cli.sim.fil.board import build_harness
    from balbot_cli.sim.fil.run import build_firmware_image

    params = load_params(path)
    dr, filt, files = export_files(params, edit)
    if core is not None:
        (work / "core").mkdir(parents=True, exist_ok=True)
        (work / "core" / "core.a").write_bytes(core.read_bytes())
    fw = build_firmware_image(files, work, defines=("-DBALBOT_SERIAL=Serial1",))
    return Built(params=params, design=dr, filt=filt, files=files, firmware=fw,
                 symbols=symbols(fw.elf), harness=build_harness(work / "harness"), work=work)


def seed(work: Path, built: Built) -> Path:
    """``work`` given ``built``'s Arduino core (core.a: the IDE's flags, independent of the
    robot and the export) and its harness (named by its source's hash), so that a build or
    ``verify --engine simavr`` there compiles only the sketch, as it would on a second run in
    the same folder; the bytes are those a build there would make."""
    (work / "core").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(built.work / "core" / "core.a", work / "core" / "core.a")
    (work / "harness").mkdir(parents=True, exist_ok=True)
    shutil.copy2(built.harness, work / "harness" / built.harness.name)
    return work


def life_states(run) -> list[str]:
    """The sketch's life-cycle states in order (repeats collapsed)."""
    return [s for _, s in run.life]


def deg(x: float) -> float:
    return math.degrees(x)
