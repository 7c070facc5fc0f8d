"""The LT3D study in the library: what it is (``definition``: trainings, splits, rows and their
bases), its tables and figures (``tables``, ``plots``), and how its steps run (``launchers``: in
this process, or as jobs through submitit, a SLURM cluster or submitit's local executor).
``lt3d-fuse reproduce`` (``lt3d.cli.reproduce_cmd``) orders the steps.
"""
