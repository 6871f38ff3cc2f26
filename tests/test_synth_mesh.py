"""``depthmt synth --geometry mesh``: the Embree engine agrees with the analytic caster, renders are
deterministic, the new shapes are there, and without embreex the CLI refuses in one line."""

from __future__ import annotations

import builtins
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.synth import generate, meshes, pipeline, raycast, rig
from depthcli.synth.geometry import Geometry
from depthcli.synth.materials import CAR_BODY, FACADE, FOLIAGE, GLASS, PERSON, TYRE
from depthcli.synth.scene import make_scene

SMALL = (248, 75)
MISSING_HINT = "pip install 'depthmt[mesh]'"


def _camera_rays(settings: pipeline.Settings, scene, frame: int):
    camera = settings.camera
    pose = rig.rig_pose(scene, frame, camera.lidar_height_m)
    origin, world_to_cam, dirs = rig.camera_world(camera, pose)
    k = camera.K
    bounds = raycast.pinhole_bounds(origin, world_to_cam, k[0, 0], k[1, 1], k[0, 2], k[1, 2], camera.width, camera.height)
    return origin, dirs, bounds


def _files(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "stats.json"}


def test_tessellated_box_and_cylinder_are_closed_and_face_outwards():
    for tris, normals in (meshes.box((0, 0, 0), (1, 2, 3)), meshes.cylinder((0, 0, 0), (1, 1, 0.3), 0.5, 12),
                          meshes.ellipsoid((1, 2, 3), (1, 2, 0.5), 2)):
        face = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        assert (np.einsum("ij,ij->i", face, normals.mean(axis=1)) > 0).all()
        # closed: every edge is used once in each direction
        edges = np.round(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), 5).reshape(-1, 6)
        forward = {tuple(e) for e in edges}
        assert all(tuple(np.concatenate([e[3:], e[:3]])) in forward for e in edges)


def test_mesh_cast_known_values():
    pytest.importorskip("embreex")
    from depthcli.synth import embree_cast

    g = Geometry(np.array([[10.0, -1.0, 0.0]]), np.array([[12.0, 1.0, 2.0]]), np.array([[5.0, 4.0, 0.5, 0.0, 3.0]]),
                 np.zeros((0, 3)), np.zeros((0, 3)))
    dirs = np.array([[[1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 0, -0.5], [0, 0, 1]]], dtype=np.float32)
    hits = embree_cast.cast(np.array([0.0, 0.0, 1.0]), dirs, g, cylinder_segments=256)
    np.testing.assert_allclose(hits.t[0, :2], [10.0, 5.0], rtol=1e-6)  # t in units of |dir|
    assert list(hits.prim[0]) == [0, 0, raycast.SKY_ID, raycast.GROUND_ID, raycast.SKY_ID]
    np.testing.assert_allclose(hits.t[0, 3], 2.0, rtol=1e-6)  # the analytic ground plane
    np.testing.assert_allclose(hits.n[0, 0], [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hits.n[0, 3], [0, 0, 1], atol=1e-6)
    side = embree_cast.cast(np.array([5.0, 0.0, 1.0]), np.array([[[0, 1, 0]]], dtype=np.float32), g, cylinder_segments=256)
    assert side.prim[0, 0] == 1
    np.testing.assert_allclose(side.t[0, 0], 3.5, rtol=1e-4)  # the cylinder's face at y = 4 - 0.5


def test_mesh_engine_agrees_with_the_analytic_caster_on_the_same_scene():
    pytest.importorskip("embreex")
    from depthcli.synth import embree_cast

    settings = pipeline.Settings("unused", 2, 3, 90000, 620, 188, "kitti", ())
    for index in range(2):
        scene = pipeline.get_scene(settings, pipeline.KITTI, index)
        world = embree_cast.MeshWorld(scene.geometry, scene.speed_mpf, cylinder_segments=64, sphere_subdivisions=4)
        for frame in (0, 2):
            geometry = scene.geometry_at(frame)
            origin, dirs, bounds = _camera_rays(settings, scene, frame)
            analytic = raycast.cast(origin, dirs, geometry, bounds)
            mesh = world.frame(geometry).cast(origin, dirs, bounds)
            both = np.isfinite(analytic.t) & np.isfinite(mesh.t)
            assert both.mean() > 0.5
            rel = np.abs(mesh.t[both] - analytic.t[both]) / analytic.t[both]
            assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.01
            assert (mesh.prim == analytic.prim).mean() > 0.99
            assert ((mesh.prim == raycast.SKY_ID) == (analytic.prim == raycast.SKY_ID)).mean() > 0.995


def test_mesh_scene_keeps_the_street_and_adds_the_new_shapes():
    pytest.importorskip("embreex")
    settings = pipeline.Settings("unused", 2, 3, 90000, 620, 188, "kitti", (), geometry="mesh")
    analytic = make_scene(pipeline._rng(settings, pipeline.KITTI, 1, 0, 0), 3)
    mesh = pipeline.get_scene(settings, pipeline.KITTI, 1)
    facade = analytic.material[:len(analytic.geometry.box_lo)] == FACADE
    mesh_facade = mesh.material[:len(mesh.geometry.box_lo)] == FACADE
    np.testing.assert_array_equal(analytic.geometry.box_lo[facade], mesh.geometry.box_lo[mesh_facade])  # same street
    assert len(analytic.geometry.ell_c) > 0 and len(mesh.geometry.ell_c) == 0  # foliage became leaf clusters
    part_material = mesh.material[mesh.geometry.n_analytic:]
    for material in (CAR_BODY, GLASS, TYRE, PERSON, FOLIAGE):
        assert (part_material == material).any()
    assert (mesh.part_speed_mpf != 0).any()  # traffic and cyclists move

    seen, near_person = set(), False
    for index in range(2):
        for frame in range(3):
            f = pipeline._Frame(settings, pipeline.KITTI, index, frame)
            materials = f.scene.material[f.hits.prim[f.hits.prim >= 0]]
            seen |= set(np.unique(materials).tolist())
            person = (f.hits.prim >= 0) & (f.scene.material[np.maximum(f.hits.prim, 0)] == PERSON)
            near_person |= bool(((f.depth_m > 3) & (f.depth_m < 15) & person).any())
            assert np.isfinite(f.surface.n).all() and np.allclose(np.linalg.norm(f.surface.n, axis=1), 1, atol=1e-3)
    assert {GLASS, TYRE, PERSON, FOLIAGE, CAR_BODY} <= seen
    assert near_person


def test_mesh_renders_are_byte_identical_for_a_seed_whatever_the_worker_count(tmp_path):
    pytest.importorskip("embreex")
    kwargs = dict(scenes=1, frames=2, seed=11, layout="both", size=SMALL, variations=("clone",), geometry="mesh")
    generate(tmp_path / "a", workers=1, **kwargs)
    generate(tmp_path / "b", workers=2, **kwargs)
    generate(tmp_path / "c", workers=1, **{**kwargs, "geometry": "analytic"})
    first, second, analytic = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert sorted(first) == sorted(second) == sorted(analytic)
    assert [k for k in first if first[k] != second[k]] == []
    assert any(first[k] != analytic[k] for k in first if k.endswith(".png"))


def test_cli_mesh_run(tmp_path):
    pytest.importorskip("embreex")
    out = tmp_path / "synth"
    result = CliRunner().invoke(main, ["synth", str(out), "--layout", "kitti", "--scenes", "1", "--frames", "1",
                                       "--size", "248x75", "--geometry", "mesh", "--workers", "1", "-q"])
    assert result.exit_code == 0, result.output
    assert '"geometry": "mesh"' in (out / "stats.json").read_text()
    assert (out / "preview.png").is_file()


def test_cli_refuses_mesh_without_embreex_in_one_line_and_writes_nothing(tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_embreex(name, *args, **kwargs):
        if name == "embreex" or name.startswith("embreex."):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_embreex)
    for module in [m for m in sys.modules if m == "embreex" or m.startswith("embreex.")]:
        monkeypatch.delitem(sys.modules, module)
    out = tmp_path / "synth"
    result = CliRunner().invoke(main, ["synth", str(out), "--geometry", "mesh", "--scenes", "1", "--frames", "1"])
    assert result.exit_code != 0
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and MISSING_HINT in lines[0], result.output
    assert "Traceback" not in result.output and not isinstance(result.exception, ImportError)
    assert not out.exists()
    with pytest.raises(Exception, match=r"depthmt\[mesh\]"):
        generate(out, 1, 1, geometry="mesh")
    assert not out.exists()


def test_importing_synth_and_an_analytic_run_do_not_import_embreex(tmp_path):
    code = ("import sys; import depthcli.synth, depthcli.cli.synth_cmd; from depthcli.synth import generate; "
            f"generate({str(tmp_path)!r}, 1, 1, layout='vkitti', size=(32, 16), workers=1, variations=('clone',)); "
            "print('embreex' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
