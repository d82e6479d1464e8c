"""Parameter files of test robots (TOML text), shared by the yaw and MuJoCo-verify tests."""

from __future__ import annotations

from balbot_cli.robot.params import default_params_text

# The lab file from the motor section on: motor, friction, battery, PWM, encoder, IMU, design.
_REST = default_params_text()[default_params_text().index("# --- DC gearmotor"):]

#: A simple robot of boxes and cylinders with hand-checkable yaw inertia: a chassis box on the
#: axis, two mirrored pods off it (y), two boxes off it in x whose moments cancel (m x:
#: 0.06 * 0.03 = 0.09 * 0.02), cylinder wheels and rotors along y; gear ratio 20.
SIMPLE = """
name = "boxes-and-cylinders"

[[body]]
name = "chassis"
mass = "500 g"
com = [0, 0, "80 mm"]
shape = { type = "box", depth = "80 mm", width = "160 mm", height = "120 mm" }

[[body]]
name = "pod"
mass = "100 g"
com = [0, "50 mm", "30 mm"]
shape = { type = "box", depth = "20 mm", width = "30 mm", height = "40 mm" }
mirror = true

[[body]]
name = "front"
mass = "60 g"
com = ["30 mm", 0, "100 mm"]
shape = { type = "box", depth = "10 mm", width = "50 mm", height = "20 mm" }

[[body]]
name = "back"
mass = "90 g"
com = ["-20 mm", 0, "50 mm"]
shape = { type = "box", depth = "30 mm", width = "40 mm", height = "10 mm" }

[wheel]
name = "wheel"
mass = "50 g"
com = [0, "90 mm", 0]
shape = { type = "cylinder", axis = "y", radius = "40 mm", height = "20 mm" }
mirror = true

[rotor]
name = "rotor"
mass = "30 g"
com = [0, "40 mm", "-5 mm"]
shape = { type = "cylinder", axis = "y", radius = "10 mm", height = "30 mm" }
mirror = true

""" + _REST.replace("gear_ratio = 30", "gear_ratio = 20", 1)

#: A Balboa-32U4-like robot from the public lumped parameters
#: (/work/shared/reference/balboa_32u4.md): body 291.3 g with its CoM 14.264 mm above the
#: axle and Iyy 2.29712e-4 kg m^2 (Ixx, Izz not published: assumed), wheels 19.7 g, r 40 mm,
#: I 2.3e-5 kg m^2, track 107 mm, N 110.103, identified motor constants, 7.2 V.  Assumed:
#: the rotor (2 g, 30 mm off the centre, 1.6e-8 kg m^2), small gearbox and rolling friction,
#: IMU 20 mm above the axle, 9-bit PWM (the real one has +-400 steps).
BALBOA = """
name = "balboa-like"
gravity = "9.81 m/s^2"

[[body]]
name = "body"
mass = "291.3 g"
com = [0, 0, "14.264 mm"]
shape = { type = "moments", moments = [3.0e-4, 2.29712e-4, 2.6e-4] }

[wheel]
name = "wheel"
mass = "19.7 g"
com = [0, "53.5 mm", 0]
shape = { type = "moments", moments = [1.2e-5, 2.3e-5, 1.2e-5] }
radius = "40 mm"
mirror = true

[rotor]
name = "rotor"
mass = "2 g"
com = [0, "30 mm", "5 mm"]
shape = { type = "moments", moments = [1.0e-8, 1.6e-8, 1.0e-8] }
mirror = true

[motor]
gear_ratio = 110.103

[motor.constants]
resistance = "2.6986216767774964 ohm"
torque_constant = "3.382287e-3 N*m/A"
back_emf_constant = "3.067344e-3 V*s/rad"
friction = "1e-9 N*m*s/rad"

[friction]
gearbox = "1e-4 N*m*s/rad"
wheel = "1e-4 N*m*s/rad"

[battery]
voltage = "7.2 V"

[pwm]
bits = 9

[encoder]
counts_per_rev = 12

[imu]
position = [0, 0, "20 mm"]
axes = ["x", "y", "z"]

[imu.accelerometer]
bits = 16
full_scale = "8 g0"
bandwidth = "100 Hz"
noise_density = "90e-6 g0/Hz^0.5"

[imu.gyroscope]
bits = 16
full_scale = "1000 deg/s"
bandwidth = "100 Hz"
noise_density = "0.007 deg/s/Hz^0.5"

[design]
ts = "10 ms"
"""


def load(text: str, tmp_path_factory, name: str):
    """Write ``text`` to a temporary file and load it."""
    from balbot_cli.robot.params import load_params

    path = tmp_path_factory.mktemp(name) / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return load_params(path)

