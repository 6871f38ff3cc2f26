"""``depthmt weights list|verify|trust|share|average``."""

from __future__ import annotations

import sys
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from .common import EXIT_OK, EXIT_SOME_FAILED, console, error_line, handle_errors


def _size(n: int | None) -> str:
    return "-" if n is None else f"{n / 1e6:.1f} MB"


def _value(name: str, value: object) -> str:
    """``name value``: a whole number as it is (3286 mm, not 3.29e+03), a fraction to 3 significant digits."""
    if isinstance(value, float):
        return f"{name} {value:.3g}"
    return f"{name} {value}"


def _metrics(metrics: dict) -> str:
    parts = []
    for task, values in metrics.items():
        if isinstance(values, dict):
            shown = ", ".join(_value(k, v) for k, v in list(values.items())[:4])
            parts.append(f"{task}: {shown}")
    return "; ".join(parts) or "-"


@click.group("weights")
def weights_group() -> None:
    """Weights registered in weights_manifest.json (and $DEPTHMT_HOME/weights_manifest.json)."""


@weights_group.command("list")
@handle_errors
def list_cmd() -> None:
    """Name, size, whether the file is present (and where), and measured metrics."""
    from ..weights import Manifest, home_dir, locate

    manifest = Manifest.load()
    table = Table(title=f"depthmt weights (home: {home_dir()})", title_justify="left")
    missing = 0
    for column in ("name", "size", "status", "trained on", "metrics"):
        table.add_column(column, overflow="fold")
    for name, entry in manifest.entries.items():
        label = f"{name} (default)" if name == manifest.default else name
        if entry.file is None:
            status = "architecture only"
        else:
            where = locate(entry)
            status = f"present: {where}" if where else ("downloadable" if entry.urls else "missing")
            missing += where is None and not entry.urls
        table.add_row(label, _size(entry.size), status, entry.trained_on, _metrics(entry.metrics))
    Console(width=160 if not sys.stdout.isatty() else None).print(table)
    if missing:
        console.print(f"missing weights: the installed package ships the default only; copy an entry's file from "
                      f"the depthmt repository's depthcli/checkpoints/ into {home_dir()}, or rebuild it with the "
                      "recipe in its model card (docs/model-card-NAME.md)", markup=False)
    if manifest.default is None:
        console.print("no default weights are registered yet; train with `depthmt train`", markup=False)


@weights_group.command("verify")
@click.argument("names", nargs=-1)
@handle_errors
def verify_cmd(names) -> None:
    """Check present weights files (all, or NAMES) against their manifest sha256."""
    from ..errors import WeightsError
    from ..weights import Manifest, locate, verify_file

    manifest = Manifest.load()
    unknown = [n for n in names if n not in manifest.entries]
    if unknown:
        raise WeightsError(f"unknown weights: {', '.join(unknown)} (known: {', '.join(manifest.entries)})")
    bad = 0
    for name in names or list(manifest.entries):
        entry = manifest.entries[name]
        if entry.file is None:
            click.echo(f"{name}: architecture only, nothing to verify")
            continue
        where = locate(entry)
        if where is None:
            click.echo(f"{name}: not present ({entry.file})")
            bad += bool(names)
            continue
        try:
            verify_file(where, entry.sha256, entry.size)
            click.echo(f"{name}: OK  {where}  sha256 {entry.sha256}")
        except WeightsError as exc:
            error_line(f"{name}: {exc}")
            bad += 1
    raise SystemExit(EXIT_SOME_FAILED if bad else EXIT_OK)


@weights_group.command("trust")
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@handle_errors
def trust_cmd(path: Path) -> None:
    """Record PATH's sha256 in PATH.sha256 so it can be used with --weights PATH.

    The file is first read safely (tensors and plain data only, nothing executed) to check
    that it is a depthmt checkpoint.
    """
    from ..weights import read_checkpoint, sha256_file, write_sidecar

    read_checkpoint(path, None)
    digest = sha256_file(path)
    write_sidecar(path, digest)
    click.echo(f"{path}: sha256 {digest} recorded in {path.name}.sha256")


@weights_group.command("share")
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--from", "sources", multiple=True, required=True, metavar="NETWORK=NAME",
              help="a network (sg or dg) that manifest entry NAME's file holds bit for bit; repeatable")
@click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="the new, smaller checkpoint (and its .sha256 side file)")
@handle_errors
def share_cmd(path: Path, sources: tuple[str, ...], out: Path) -> None:
    """Write PATH without the networks another entry's file holds bit for bit (e.g. a DG trained with
    `depthmt train-dg` on the default's SG: --from sg=small-snap). Loading it reads them from there."""
    from ..errors import WeightsError
    from ..weights import NETWORKS, split_checkpoint

    shared = {}
    for text in sources:
        network, _, name = text.partition("=")
        if network not in NETWORKS or not name:
            raise click.BadParameter(f"{text!r}: expected NETWORK=NAME with NETWORK one of {', '.join(NETWORKS)}",
                                     param_hint="--from")
        shared[network] = name
    if out.exists() or out.resolve() == path.resolve():
        raise WeightsError(f"{out}: already exists; choose another --out (nothing was written)")
    digest = split_checkpoint(path, out, shared)
    click.echo(f"{out}: {out.stat().st_size / 1e6:.1f} MB (from {path.stat().st_size / 1e6:.1f} MB), sha256 {digest}; "
               f"takes {', '.join(f'{n.upper()} from {v}' for n, v in shared.items())}")


@weights_group.command("average")
@click.argument("runs", nargs=-1, required=True)
@click.option("--base", metavar="NAME|PATH", help="the weights the runs were fine-tuned from, mixed in with --base-weight")
@click.option("--base-weight", type=click.FloatRange(0.0, 1.0, max_open=True), default=None,
              help="its share of the average, 0 <= w < 1 [0.5 with --base]")
@click.option("--networks", default="sg,dg", show_default=True,
              help="the networks to average; the others are --base's, bit for bit (e.g. dg: a train-dg run into the default)")
@click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="the averaged checkpoint (and its .sha256 side file)")
@handle_errors
def average_cmd(runs: tuple[str, ...], base: str | None, base_weight: float | None, networks: str, out: Path) -> None:
    """Average RUNS (names or paths, one design) in weight space, and with --base the weights they were
    fine-tuned from: OUT = w * BASE + (1 - w) * mean(RUNS). small-wise (the default's networks) is one; see its model card."""
    from ..averaging import average_checkpoints
    from ..errors import WeightsError
    from .common import check_output_file

    if base_weight is not None and base is None:
        raise click.BadParameter("needs --base (the weights to give that share to)", param_hint="--base-weight")
    chosen = tuple(n.strip() for n in networks.split(",") if n.strip())
    if not chosen or set(chosen) - {"sg", "dg"}:
        raise click.BadParameter(f"{networks!r}: expected sg, dg or sg,dg", param_hint="--networks")
    if base is None and set(chosen) != {"sg", "dg"}:
        raise click.BadParameter("needs --base (the networks not averaged are taken from it)", param_hint="--networks")
    if out.exists():
        raise WeightsError(f"{out}: already exists; choose another --out (nothing was written)")
    check_output_file(out, "--out")
    weight = 0.5 if base is not None and base_weight is None else (base_weight or 0.0)
    digest = average_checkpoints(list(runs), out, base, weight, chosen)
    parts = ([f"{weight:g} x {base}"] if base else []) + [f"{(1 - weight) / len(runs):.3g} x each of {len(runs)} run(s)"]
    rest = "" if len(chosen) == 2 else f" ({', '.join(n.upper() for n in chosen)} only; the rest {base}'s)"
    click.echo(f"{out}: {' + '.join(parts)}{rest}, sha256 {digest}")
