"""The views an engineer asks for (equations, transfer functions, loop responses, root
locus, filter views), designs side by side (compare), python-control interop, and the
stage functions that chain the floors below (model, design, filter, verdict).

Imports every numerics floor; never ``render``, ``api`` or ``cli``.
"""
