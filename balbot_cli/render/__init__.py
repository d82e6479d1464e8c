"""Rendering: text tables, JSON-ready dicts, CSV, matplotlib figures (deterministic SVG) and
the HTML/Markdown report.  Numbers in, strings or bytes out; nothing here writes a file.

Imports the numerics floors (for their result types); never ``api`` or ``cli``.
"""
