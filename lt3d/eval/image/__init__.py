"""COCO-style 2D evaluation of Boxes2D tables (``lt3d-fuse eval2d``): inputs, matching,
accumulation and summary in their own modules, as the 3D evaluator is split.
"""
