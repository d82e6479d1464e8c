"""Firmware in the loop: the exported sketch, built as the Arduino IDE builds it, running on
simavr's ATmega32U4 against balbot's plant (``balbot verify --engine simavr``).

``harness.c`` is the board (libsimavr: the IMU on the TWI bus, the encoders' edges, the PWM
and direction pins, the battery divider's ADC input, USART1); :mod:`.board` builds and drives
it; :mod:`.chips` is the IMU chips' register semantics from their datasheets; :mod:`.loop` the
closed loop with the plant; :mod:`.run` the scenarios and the comparison with
:func:`balbot_cli.sim.simulate.simulate`.
"""
