"""Data package: the URDF of the surgical tool (installed as ``app.assets``)."""
