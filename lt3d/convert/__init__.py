"""Converters between external formats (nuScenes JSON, AV2 feather/CSV, 2D text files) and tables."""
