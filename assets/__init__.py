"""Data package: the URDF of the surgical tool and the obstacle meshes (installed as
``app.assets``; ``make_meshes.py`` generates the meshes)."""
