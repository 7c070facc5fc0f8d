"""lt3d-fuse: long-tailed 3D detection toolkit.

Detection tables (``lt3d.tables``) are the contract; post-hoc fusion stages live in
``lt3d.fusion``, the LT3D evaluator in ``lt3d.eval``, dataset readers in ``lt3d.data`` and the
PyTorch detectors in ``lt3d.detectors`` (imported lazily: importing ``lt3d`` never imports torch).
"""

from lt3d.errors import LT3DError

__all__ = ["LT3DError"]
__version__ = "0.1.0"
