"""One module per command of :mod:`balbot_cli.cli.app`.
"""
