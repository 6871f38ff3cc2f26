"""``depthmt export``: write estimate / complete as a TorchScript or ONNX file (any H x W)."""

from __future__ import annotations

from pathlib import Path

import click

from .common import EXIT_USAGE, check_output_file, console, fail, handle_errors


@click.command("export")
@click.option("--weights", default=None, metavar="NAME|PATH", help="Manifest name or checkpoint path [default: the manifest's default].")
@click.option("--format", "fmt", type=click.Choice(["torchscript", "onnx"]), default="torchscript", show_default=True,
              help="torchscript (torch.jit.load) or onnx (needs: pip install 'depthmt[export]').")
@click.option("--task", type=click.Choice(["estimate", "complete"]), default="estimate", show_default=True,
              help="estimate: B x 3 x H x W RGB in [0, 1]; complete: B x 1 x H x W sparse metres (0 = none).")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True, help="File to write.")
@click.option("--overwrite", is_flag=True, help="Replace the output file if it exists.")
@handle_errors
def export_cmd(weights, fmt, task, output: Path, overwrite: bool) -> None:
    """Export one task as a self-contained graph: fp32, BatchNorm folded, dynamic batch / H / W.

    Padding to the network stride (edge replicate for RGB, zeros for sparse depth) and the
    crop back are inside the graph, so any input size works. The output is B x 1 x H x W
    depth in metres.
    """
    from .. import export
    from ..batch import UsageError
    from ..inference import build_model
    from ..weights import load_resolved

    if output.exists() and not overwrite:
        raise UsageError(f"{output} exists; pass --overwrite to replace it")
    if not output.parent.is_dir():
        raise UsageError(f"{output.parent}: no such folder for the output file")
    check_output_file(output, "-o")
    config, state, resolved = load_resolved(weights)
    model = build_model(config, state, str(resolved.path))
    try:
        export.export(model, task, fmt, output, overwrite=True)
    except OSError as exc:  # e.g. the disk is full or the folder turned read-only: nothing partial is left
        fail(f"{output}: cannot write the export ({exc.strerror or exc}); choose another -o", EXIT_USAGE)
    console.print(f"export: {task} ({fmt}, any H x W) from {resolved.path} -> {output}", markup=False)
