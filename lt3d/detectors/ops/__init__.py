"""Tensor operations shared by the detectors: pillar scatter, box coding, BEV IoU and NMS, losses."""
