"""The tests' reference bridges and child processes: the devkit, pycocotools and IJCV-release
bridges (``devkit_bridge``, ``coco_bridge``, ``ijcv_reference``), the brute-force references
(``references``), and the scripts the multi-process tests launch (``ddp_check``,
``attempt_store_check``). Test files import them as ``from support.X import ...``.
"""
