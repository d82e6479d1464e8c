"""Simulation: the nonlinear robot closed around the firmware's controller (scalar and batched
runs sharing one step), Monte Carlo over ``[tolerance]`` (robust), and the adapters to
other engines (MuJoCo, its model in ``mjcf``).

Imports ``firmware``, ``design`` and the floors below; never ``analysis``, ``render``,
``api`` or ``cli``.
"""
