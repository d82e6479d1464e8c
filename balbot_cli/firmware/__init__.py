"""The firmware: the controller spec (the difference equations the C runs, in Python), its
configuration, the C99 sources generated from the template files in ``templates/``, the
Arduino/PlatformIO layouts, the JSON export and the test vectors.

Imports ``design`` and the floors below it; never ``sim``, ``analysis``, ``render``,
``api`` or ``cli``.
"""
