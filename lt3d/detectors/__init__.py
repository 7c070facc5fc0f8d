"""PyTorch detector plug-ins (CenterPoint, PointPillars, FCOS3D, a light CenterNet2).

Not implemented yet: no detector issue has been worked on. When they land, torch is imported
lazily inside this subpackage only, so ``lt3d``, ``lt3d.fusion`` and ``lt3d.eval`` stay torch-free.
"""
