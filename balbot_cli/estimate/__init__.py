"""Estimators: the complementary tilt filters, the velocity filter and the runtime
estimators the firmware runs, and the filter stage (options, result, its checks).

Imports ``robot`` and the ground modules only.
"""
