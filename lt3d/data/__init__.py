"""Dataset readers: nuScenes-format datasets, mmdet3d info files, Argoverse 2."""
