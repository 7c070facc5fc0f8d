"""Detector input: LiDAR sources per dataset format, augmentation, copy-paste, class-balanced sampling."""
