"""The robot as described: units, the parameter file (schema, loading, presets, the cache),
the composite bodies, the nonlinear and linear plant with the DC motor, the yaw model, the
sensors' physics and the manufacturing tolerances.

The ground floor: imports only :mod:`balbot_cli.errors`, :mod:`balbot_cli.warnings` and
:mod:`balbot_cli.fileio`; never ``estimate``, ``design``, ``firmware``, ``sim``,
``analysis``, ``render``, ``api`` or ``cli``.
"""
