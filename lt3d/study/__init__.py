"""The LT3D study in the library: what it is (``definition``: trainings, splits, rows and their
bases), its steps (``steps``: each a library call with its ``lt3d-fuse`` command line), how they
run in order and resume (``runner.run_study``), its tables and figures (``tables``, ``plots``),
where the long steps run (``launchers``: in this process, or as jobs through submitit, a SLURM
cluster or submitit's local executor), and one detector over training seeds (``seeds``).
``lt3d-fuse reproduce`` is the study's command line.
"""
