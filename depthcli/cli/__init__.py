"""The ``depthmt`` command line. The only place that imports click and rich.

Sub-commands live in their own modules and are imported only when run, so that
``depthmt --help`` starts fast (no torch import).

Exit codes: 0 success; 1 some inputs failed (the rest were processed); 2 usage error
(bad option, missing input, unusable output folder); 3 weights missing or refused.
"""

from __future__ import annotations

import importlib

import click

from .. import __version__

#: name -> (module, attribute, one-line help shown by `depthmt --help`)
COMMANDS = {
    "estimate": ("depthcli.cli.predict", "estimate_cmd", "Monocular depth: RGB images -> metric depth maps (SG -> DG)."),
    "complete": ("depthcli.cli.predict", "complete_cmd", "Depth completion: sparse LiDAR PNGs -> dense depth (DG)."),
    "weights": ("depthcli.cli.weights_cmd", "weights_group", "List, verify, trust, share and average weights files."),
    "export": ("depthcli.cli.export_cmd", "export_cmd", "Export estimate / complete to TorchScript or ONNX (dynamic H x W)."),
    "synth": ("depthcli.cli.synth_cmd", "synth_cmd", "Generate KITTI / Virtual KITTI style synthetic driving data with LiDAR."),
    "train": ("depthcli.cli.train_cmd", "train_cmd", "Train SG + DG with the paper's recipe (KITTI + Virtual KITTI)."),
    "train-dg": ("depthcli.cli.train_dg_cmd", "train_dg_cmd", "Fit DG to raw LiDAR scans alone (held-out rings / points)."),
    "eval": ("depthcli.cli.eval_cmd", "eval_group", "Score on the Eigen split or the KITTI depth completion devkit protocol."),
}


class LazyGroup(click.Group):
    """A group whose sub-commands are imported on first use."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[name]
        return getattr(importlib.import_module(module), attr)

    def format_commands(self, ctx, formatter):
        rows = [(name, help_) for name, (_, _, help_) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="depthmt")
def main() -> None:
    """depthmt: depth estimation and LiDAR depth completion for driving scenes.

    \b
      depthmt estimate img_dir/ -o out/       RGB -> metric depth (KITTI 16-bit PNGs)
      depthmt complete lidar_pngs/ -o out/    sparse LiDAR depth -> dense depth
      depthmt weights list                    available weights

    Exit codes: 0 ok, 1 some inputs failed, 2 usage error, 3 weights missing or refused.
    """
