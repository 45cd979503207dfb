"""Random scenes: reproducible from the seed, valid on their structure, within the drawn ranges; marks render."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from cli.main import main
from flightplan.spec import MarkSpec, SurfaceSpec
from geometry.optics import Intrinsics, pose_from_attitude
from geometry.specs import BoxSpec
from simulator.random_scene import CRACK_KINDS, RandomSceneOptions, random_scene, write_random_scene
from simulator.render import Renderer
from simulator.scene import load_scene

SEEDS = range(40)


def _gsd_mm(scene, scale: float) -> float:
    camera = scene.spec.camera
    pitch_mm = camera.sensor_width_mm / (camera.width_px * scale)
    return scene.spec.mission.standoff_m * 1000.0 * pitch_mm / camera.focal_mm


def test_a_seed_gives_the_same_scene_and_seeds_differ(tmp_path) -> None:
    first, again = write_random_scene(tmp_path / "a.yaml", 11), write_random_scene(tmp_path / "b.yaml", 11)
    assert (tmp_path / "a.yaml").read_text() == (tmp_path / "b.yaml").read_text()
    assert first.yaml_text() == again.yaml_text()
    assert random_scene(12).yaml_text() != first.yaml_text()


def test_scenes_load_and_stay_in_their_ranges(tmp_path) -> None:
    kinds, structures, marks = set(), set(), set()
    for seed in SEEDS:
        path = tmp_path / f"{seed}.yaml"
        scene = write_random_scene(path, seed)
        spec, chart = load_scene(path)  # every crack and mark on the structure, on one face
        assert spec == scene.spec
        assert 0.3 - 1e-6 <= _gsd_mm(scene, 0.5) <= 1.2 + 1e-6
        assert 3 <= len(spec.cracks) <= 8
        for crack in spec.cracks:
            widths = crack.width_mm if isinstance(crack.width_mm, list) else [crack.width_mm]
            assert max(widths) <= 3.0 * math.exp(3 * 0.15) and min(widths) >= 0.05
        kinds |= set(scene.crack_kinds.values())
        structures.add(spec.structure.type)
        marks |= {m.kind for m in spec.surface.marks}
    assert kinds == set(CRACK_KINDS)
    assert structures == {"cylinder", "box"}
    assert len(marks) >= 8


def test_cracks_beside_a_joint_run_level_within_two_to_thirty_mm_of_its_edge() -> None:
    checked = 0
    for seed in SEEDS:
        scene = random_scene(seed)
        joints = scene.spec.surface.joints
        for crack in scene.spec.cracks:
            if scene.crack_kinds[crack.id] != "along_joint":
                continue
            heights = np.array([float(p[-1]) for p in crack.points])
            gaps_mm = [min(abs(h - j.height_m) * 1000.0 - j.width_mm / 2.0 for j in joints) for h in heights]
            assert min(gaps_mm) >= 2.0 - 1e-6 and max(gaps_mm) <= 30.0 + 1e-6, (seed, crack.id, gaps_mm)
            checked += 1
    assert checked >= 5


def test_without_distractors_no_marks() -> None:
    assert all(not random_scene(seed, RandomSceneOptions(distractors=False)).spec.surface.marks for seed in SEEDS)


def test_a_mark_scales_the_albedo_under_it_by_its_factor() -> None:
    pier = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=3.0)
    mark = MarkSpec(kind="cable", points=[["south", 1.0, 1.2], ["south", 1.0, 1.8]], width_mm=40.0, albedo_factor=0.4)
    plain, marked = SurfaceSpec(seed=3, formwork_m=None), SurfaceSpec(seed=3, formwork_m=None, marks=[mark])
    intr = Intrinsics(160, 120, 1000.0, 1000.0, 80.0, 60.0)
    pose = pose_from_attitude(np.array([0.0, -0.6 - 1.0, 1.5]), 0.0, 0.0)  # 1 mm per pixel, facing the mark
    area = (0.0, 10.0, 0.0, 3.0)
    ratio = Renderer(pier, marked, [], area).render(intr, pose).radiance / Renderer(pier, plain, [], area).render(
        intr, pose).radiance
    assert np.allclose(ratio[30:90, 75:86], 0.4, atol=1e-3)  # the band's flat middle (40 mm, 20 mm soft edges)
    assert np.allclose(ratio[:, :40], 1.0) and np.allclose(ratio[:, 120:], 1.0)  # beyond it, untouched


def test_cli_prints_the_seed_and_writes_a_scene(tmp_path, capsys) -> None:
    assert main(["random-scene", "-o", str(tmp_path / "s.yaml"), "--seed", "4"]) == 0
    assert "seed 4:" in capsys.readouterr().out
    assert (tmp_path / "s.yaml").read_text() == random_scene(4).yaml_text()
    assert main(["random-scene", "-o", str(tmp_path / "n.yaml")]) == 0
    seed = int(capsys.readouterr().out.split("seed ")[1].split(":")[0])
    assert (tmp_path / "n.yaml").read_text() == random_scene(seed).yaml_text()
    assert yaml.safe_load((tmp_path / "n.yaml").read_text())["structure"]["type"] in ("cylinder", "box")
    with pytest.raises(SystemExit) as exit_info:
        main(["random-scene", "-o", str(tmp_path / "x.yaml"), "--scale", "2"])
    assert exit_info.value.code == 2 and not (tmp_path / "x.yaml").exists()
