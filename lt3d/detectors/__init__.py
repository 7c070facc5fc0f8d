"""PyTorch detector plug-ins (CenterPoint, PointPillars) and the engines that train and run them.

Torch is imported inside this subpackage only: ``lt3d``, ``lt3d.fusion``, ``lt3d.eval`` and
``lt3d-fuse --help`` stay torch-free. Plug-ins are found through ``lt3d.detectors.registry``.
"""
