"""``depthmt synth``: write synthetic KITTI / Virtual KITTI 2 driving data with a simulated LiDAR."""

from __future__ import annotations

from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from ..sensors import CAMERA_HEIGHT_M, DEFAULT_LIDAR, KITTI_HEIGHT, KITTI_WIDTH, LIDAR_HEIGHT_M, LIDARS
from .common import EXIT_USAGE, console, fail, handle_errors

#: what the statistics mean, and the ranges real KITTI data shows (see docs/synthetic-data.md)
_STAT_ROWS = (
    ("velodyne_coverage_pct", "velodyne_raw coverage of crop pixels, %", "3.5-5.5"),
    ("visible_scan_lines", "visible scan lines (lasers with >= 20 points in the crop)", "~64"),
    ("empty_top_fraction", "empty top rows of the crop (fraction)", "0.25-0.35"),
    ("gt_coverage_pct", "annotated ground truth coverage, %", "12-25"),
    ("median_velodyne_depth_m", "median valid velodyne_raw depth, m", "8-25"),
    ("median_gt_depth_m", "median valid ground-truth depth, m", ""),
    ("frames_per_s", "frames / s (all passes and writing)", ">= 3 at 1242x375"),
)


def _size(ctx, param, value: str) -> tuple:
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT, e.g. 1242x375") from None
    return width, height


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenes", type=click.IntRange(min=1), default=2, show_default=True, help="Scenes (drives) per domain.")
@click.option("--frames", type=click.IntRange(min=1), default=20, show_default=True, help="Frames per scene (~1 m apart).")
@click.option("--seed", type=int, default=0, show_default=True, help="Same seed, same files.")
@click.option("--layout", type=click.Choice(["kitti", "vkitti", "both"]), default="both", show_default=True,
              help="kitti: KITTI depth completion + raw trees (camera look, LiDAR, annotated GT); "
                   "vkitti: Virtual KITTI 2 tree (clean render, dense depth).")
@click.option("--size", default=f"{KITTI_WIDTH}x{KITTI_HEIGHT}", show_default=True, callback=_size, metavar="WxH",
              help="Image size; intrinsics are scaled from KITTI's 1242x375 (crops too).")
@click.option("--fx", type=float, default=None, metavar="PX",
              help="Another camera: its focal length in pixels (square pixels, principal point where KITTI's "
                   "is relative to the image); written into the calibration / intrinsic files. Default: "
                   "KITTI's intrinsics scaled to --size.")
@click.option("--lidar", default=DEFAULT_LIDAR, show_default=True, metavar="NAME",
              help=f"The simulated LiDAR: {', '.join(LIDARS)} (docs/synthetic-data.md); shapes velodyne_raw, the "
                   "scans and the annotated ground truth accumulated from them.")
@click.option("--lidar-height", type=float, default=None, metavar="M",
              help="The LiDAR's height above the road in metres [default: KITTI's place, 0.08 m above the camera: "
                   f"{LIDAR_HEIGHT_M:g}]; written into calib_velo_to_cam.txt.")
@click.option("--camera-height", type=float, default=CAMERA_HEIGHT_M, show_default=True, metavar="M",
              help="The camera's height above the road in metres (the car's body raised or lowered; both layouts). "
                   "Score it with 'depthmt eval estimate --camera-height M'.")
@click.option("--camera-variety", is_flag=True,
              help="Each Virtual KITTI scene gets another car's camera: height 1.2-2.2 m, focal length 0.7-1.4 x "
                   "KITTI's, mounting pitch +-2 and roll +-1.5 degrees (recorded in stats.json; KITTI's layout keeps its camera).")
@click.option("--geometry", type=click.Choice(["analytic", "mesh"]), default="analytic", show_default=True,
              help="analytic: boxes, cylinders and ellipsoids; mesh: triangle meshes on Embree (cars with glass and "
                   "wheels, vans, trucks, leaf-cluster trees, people, cyclists, signs; needs: pip install 'depthmt[mesh]').")
@click.option("--variations", default="clone,morning,sunset,overcast,fog,rain", show_default=True,
              help="Comma-separated Virtual KITTI variations to render.")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="Worker processes; the output does not depend on it.")
@click.option("--preview/--no-preview", default=True, show_default=True,
              help="Write OUT/preview.png: RGB, LiDAR overlay and dense depth of one frame.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar or summary table.")
@handle_errors
def synth_cmd(out, scenes, frames, seed, layout, size, fx, lidar, lidar_height, camera_height, camera_variety,
              geometry, variations, workers, preview, quiet) -> None:
    """Generate KITTI / Virtual KITTI style synthetic driving data with LiDAR into OUT.

    \b
    OUT/kitti/data_depth_velodyne/{train,val}/<drive>/proj_depth/velodyne_raw/image_02/*.png
    OUT/kitti/data_depth_annotated/{train,val}/<drive>/proj_depth/groundtruth/image_02/*.png
    OUT/kitti/depth_selection/val_selection_cropped/{image,velodyne_raw,groundtruth_depth,intrinsics}/
    OUT/kitti_raw/<date>/<drive>/{image_02/data,velodyne_points/data}/ + calib_*.txt
    OUT/vkitti/SceneNN/<variation>/frames/{rgb,depth}/Camera_0/ + intrinsic.txt, extrinsic.txt
    OUT/stats.json, OUT/preview.png
    """
    from ..batch import check_output_dir
    from ..synth import generate

    from ..sensors import check_lidar_height, lidar_spec
    from ..road import check_camera_height
    from ..synth.engines import check_geometry
    from ..synth.rig import check_camera_variety, check_fx

    try:
        check_fx(fx, size[0])
        check_camera_height(camera_height)
        check_camera_variety(camera_variety, layout, fx, camera_height)
        lidar_spec(lidar)
        if lidar_height is not None:
            check_lidar_height(lidar_height)
    except ValueError as exc:  # InputError (the camera height) is one too
        fail(str(exc), EXIT_USAGE)
    check_geometry(geometry)  # mesh without embreex: one line naming the install (DepthmtError), before any work
    check_output_dir(Path(out))  # a file, a path under a file or an unwritable place: one line, before any work
    names = tuple(v.strip() for v in variations.split(",") if v.strip())
    progress = Progress(TextColumn("[bold]synth[/]"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                        console=console, disable=quiet)
    with progress:
        bar = progress.add_task("synth", total=None)

        def report(done: int, total: int) -> None:
            progress.update(bar, completed=done, total=total)

        try:
            stats = generate(out, scenes, frames, seed=seed, layout=layout, size=size, workers=workers,
                             variations=names, progress=report, preview=preview, fx=fx, lidar=lidar,
                             lidar_height_m=lidar_height, camera_height_m=camera_height,
                             camera_variety=camera_variety, geometry=geometry)
        except ValueError as exc:
            fail(str(exc), EXIT_USAGE)
    if quiet:
        return
    table = Table(title=f"depthmt synth: {stats['kitti_frames']} KITTI + {stats['vkitti_frames']} vKITTI frames "
                        f"at {size[0]}x{size[1]} in {stats['wall_s']} s ({workers} workers)")
    table.add_column("statistic")
    table.add_column("measured", justify="right")
    table.add_column("real KITTI", justify="right")
    for key, label, target in _STAT_ROWS:
        value = stats.get(key)
        table.add_row(label, "n/a" if value is None else str(value), target)
    console.print(table)
    lidar_note = f"; LiDAR {stats['lidar']} at {stats['lidar_height_m']:g} m" if stats["kitti_frames"] else ""
    lidar_note = f"; camera {stats['camera_height_m']:g} m above the road{lidar_note}"
    console.print(f"crop {stats['crop'][0]}x{stats['crop'][1]}{lidar_note}; statistics -> {Path(out) / 'stats.json'}",
                  markup=False)
