"""balbot: design and analysis toolchain for two-wheeled balancing robots.

State order everywhere: ``[gamma, theta, gamma_dot, theta_dot]`` (wheel angle,
body tilt [rad], and their rates [rad/s]); input ``u_a`` is the motor armature
voltage [V], the same on both motors.  SI units inside.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
