"""Camera geometry shared by evaluation, data, fusion and the camera detectors: the camera rig
of a cameras table (``rig``) and the projection of 3D boxes into its images (``projection``).
"""
