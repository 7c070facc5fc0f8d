"""The ``lt3d-fuse`` typer app, whose commands load when they run.

Each command module registers its commands on ``app`` when it is imported. ``COMMANDS`` names
every command's module and one-line help, so that ``lt3d-fuse --help`` lists them without
importing a command module, and ``lt3d-fuse filter ...`` imports only the module of ``filter``
(``tests/test_cli_app.py`` holds the table equal to the commands themselves).
"""

from __future__ import annotations

import importlib
from typing import Any, NamedTuple

import typer
import typer.core
import typer.main
from typer._click.utils import make_default_short_help


class CommandEntry(NamedTuple):
    module: str
    short_help: str


# In the order of ``--help``.
COMMANDS: dict[str, CommandEntry] = {
    "convert": CommandEntry(
        "lt3d.cli.tables_cmds",
        "Convert between nuScenes results JSON, AV2 feather/CSV, COCO and other 2D detection files, and lt3d Parquet.",
    ),
    "info": CommandEntry(
        "lt3d.cli.tables_cmds",
        "Kind, frame, taxonomy, rows, samples, boxes per class, score quantiles and provenance.",
    ),
    "validate": CommandEntry(
        "lt3d.cli.tables_cmds", "Check tables against the schema; print every problem, exit 1 if any."
    ),
    "eval": CommandEntry(
        "lt3d.cli.eval_cmd",
        "Evaluate predictions: nuScenes mAP/NDS, LCA 0/1/2 hierarchical AP, groups, confusion, AV2.",
    ),
    "eval2d": CommandEntry(
        "lt3d.cli.eval_cmd",
        "COCO-style 2D AP (AP@0.5, AP@[.5:.95]) per class, Many/Medium/Few group and camera.",
    ),
    "compare": CommandEntry(
        "lt3d.cli.compare_cmd",
        "Paired comparison: each table minus the first per group and class, with scene-bootstrap intervals.",
    ),
    "filter": CommandEntry(
        "lt3d.cli.fusion_cmds",
        "Keep a LiDAR box only if an RGB detection of its class lies within the radius (KD-tree).",
    ),
    "rescore": CommandEntry(
        "lt3d.cli.fusion_cmds",
        "Project LiDAR boxes into the cameras; x up on a 2D match, x down when visible but unmatched.",
    ),
    "latefuse": CommandEntry(
        "lt3d.cli.fusion_cmds",
        "Calibrated late fusion in the image plane: match projected LiDAR boxes to 2D boxes one to one, fuse "
        "matched scores (Bayes), relabel, down-weight visible-but-unmatched boxes.",
    ),
    "calibrate": CommandEntry(
        "lt3d.cli.fusion_cmds",
        "Fit late fusion's per-class c on a held-out split by the follow-up's coordinate search (objective: each "
        "class's LCA 0 AP there), and for lt3d-lf-ijcv its per-class LiDAR thresholds; the file records the split's "
        "samples and the rule.",
    ),
    "run": CommandEntry(
        "lt3d.cli.fusion_cmds", "Run a pipeline of stages given with --stage (in order) or --pipeline FILE."
    ),
    "sweep": CommandEntry(
        "lt3d.cli.fusion_cmds",
        "Evaluate the unfiltered baseline and the filter at each radius; report the best radii.",
    ),
    "ensemble": CommandEntry(
        "lt3d.cli.fusion_cmds",
        "Fuse several 3D detection tables: weighted boxes fusion with rotated IoU (or NMS / soft-NMS).",
    ),
    "synth": CommandEntry(
        "lt3d.cli.data_cmds", "Generate the synthetic long-tailed world as a nuScenes-format dataset."
    ),
    "gt": CommandEntry(
        "lt3d.cli.data_cmds",
        "Export ground truth, frames, cameras, bike racks and the 2D GT (when cameras are known) to GT_DIR for eval, "
        "eval2d and fusion.",
    ),
    "render": CommandEntry(
        "lt3d.cli.data_cmds",
        "Bird's-eye view of a sample's LiDAR with GT/predicted boxes, and its cameras with boxes: nuScenes-format "
        "dataroots, mmdet3d infos and AV2 logs.",
    ),
    "demo": CommandEntry(
        "lt3d.cli.demo_cmd",
        "Synthetic world -> GT -> CenterPoint / FCOS3D / CenterNet2-lite -> sweep, filter, rescore, eval.",
    ),
    "detectors": CommandEntry(
        "lt3d.cli.detector_cmds",
        "List the detector plug-ins (modality, presets, output table kind), or print one's config.",
    ),
    "train": CommandEntry(
        "lt3d.cli.detector_cmds",
        "Train a detector; a checkpoint per epoch, resumable, a loss curve at the end; with --val-split, evaluation "
        "every --eval-every epochs (val_metrics.csv, best.pt, val_curve.png).",
    ),
    "detect": CommandEntry(
        "lt3d.cli.detector_cmds",
        "Run a detector over a split and write one table (Boxes3D; Boxes2D for 2D detectors), every sample declared.",
    ),
    "reproduce": CommandEntry(
        "lt3d.cli.reproduce_cmd",
        "Reproduce the LT3D study: train on train, choose the filter radius and calibration on val, fuse and "
        "evaluate on test.",
    ),
}


class LazyCommandGroup(typer.core.TyperGroup):
    """A group whose commands are built from their modules when first asked for by name."""

    def list_commands(self, ctx: Any) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            command = load_command(cmd_name)
            if command is not None:
                self.commands[cmd_name] = command
        return self.commands.get(cmd_name)

    def format_commands(self, ctx: Any, formatter: Any) -> None:
        """The command list from ``COMMANDS``, shortened as click shortens a command's help."""
        limit = formatter.width - 6 - max(len(name) for name in COMMANDS)
        with formatter.section("Commands"):
            formatter.write_dl([(name, make_default_short_help(e.short_help, limit)) for name, e in COMMANDS.items()])


app = typer.Typer(
    name="lt3d-fuse",
    cls=LazyCommandGroup,
    help="Long-tailed 3D detection: detection tables, post-hoc LiDAR-RGB fusion, the LT3D evaluator.",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain click help: typer's rich help imports rich.markdown and markdown-it (~0.1 s of the
    # start-up that every `--help`, script and sweep worker pays); the help text has no markup.
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        from lt3d import __version__

        typer.echo(f"lt3d-fuse {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", help="Print the version and exit.", callback=_version, is_eager=True
    ),
) -> None:
    """Long-tailed 3D detection: detection tables, post-hoc LiDAR-RGB fusion, the LT3D evaluator."""


def load_command(name: str) -> Any:
    """The click command ``name`` (its module imported, which registers it on ``app``), or None."""
    entry = COMMANDS.get(name)
    if entry is None:
        return None
    importlib.import_module(entry.module)
    for info in app.registered_commands:
        if info.callback is not None and (info.name or typer.main.get_command_name(info.callback.__name__)) == name:
            return typer.main.get_command_from_info(
                info, pretty_exceptions_short=app.pretty_exceptions_short, rich_markup_mode=app.rich_markup_mode
            )
    return None


def all_commands() -> dict[str, object]:
    """Every command, built (all command modules imported): for the CLI reference and its test."""
    return {name: load_command(name) for name in COMMANDS}
