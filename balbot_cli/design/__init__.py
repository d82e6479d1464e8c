"""The controller design: exact (delayed) ZOH discretization, LQR weights and the DLQR with
integral action (one path, the scalar design a batch of one), margins, the loop as
implemented with its latency, the ready-to-flash verdict and the reference scenarios it
judges, and the weight sweep.

Imports ``robot``, ``estimate`` and the ground modules; never ``firmware``, ``sim``,
``analysis``, ``render``, ``api`` or ``cli``.
"""
