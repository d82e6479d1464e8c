"""The command line: the typer app and one module per command (options in, one library
call, render, write).  The only floor that prints, exits or writes files.
"""
