"""Data package: the built-in scenario files (installed as ``app.scenarios``)."""
