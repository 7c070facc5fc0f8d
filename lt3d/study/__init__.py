"""Running the LT3D study's steps: in this process, or as jobs through submitit (a SLURM cluster,
or submitit's local executor).
"""
