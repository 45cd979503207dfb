"""Per-item resume inside a stage (issue 25): a killed or failed run keeps its finished images, depth maps and
projections in the stage's partial area, and the rerun redoes only the rest, to the same outputs.

The segmentation is killed for real (SIGKILL at 80 % of 60 small images, through the runner); the depth maps
and the projection fail on purpose part-way (an item function that raises), which leaves their partial areas
as a kill would, and are then run again.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import projection.pieces
import reconstruction.dense.torch_backend as torch_backend
from core.partial import PartialStore
from core.workspace import StageName, Workspace
from pipeline import stages
from pipeline.job import load_job
from pipeline.runner import run_job
from projection.stage import ProjectionOptions, project_cracks
from reconstruction.dense.torch_backend import TorchDepthOptions, torch_depth_maps
from reconstruction.dense.views import plan_views
from reconstruction.dense.workspace import DenseWorkspace
from segmentation.segment import PARTIAL_BATCH
from tests.fixtures import REPO, STRUCTURE
from tests.outputs import comparable, files
from tests.seg_chain import registry
from tests.test_dense_maps import small  # noqa: F401  (the fixture: six simulated views, undistorted)
from tests.test_proj_stage import mission  # noqa: F401  (the fixture: the tower's views and exact features)
from tests.test_seg_widths import draw_crack

IMAGES = 60
KILL_AT = 50
"""Images done when the segmentation is killed: about 80 %, inside the fourth batch of 16 (three saved)."""


def assert_same_folder(mine: Path, theirs: Path) -> None:
    """The same files with the same bytes, ``stats.json`` aside: the same but for its timings and ``reused_items``."""
    assert files(mine) == files(theirs)
    for rel in files(theirs):
        if Path(rel).name == "stats.json":
            assert comparable(json.loads((mine / rel).read_text()), mine) == comparable(
                json.loads((theirs / rel).read_text()), theirs), rel
        else:
            assert (mine / rel).read_bytes() == (theirs / rel).read_bytes(), rel


@pytest.fixture(scope="module")
def seg_job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """60 images of 200 x 240 px with a crack each, segmented by Otsu (a tenth of a second an image)."""
    root = tmp_path_factory.mktemp("seg_resume")
    images = root / "images"
    images.mkdir()
    for k in range(IMAGES):
        gray = draw_crack(3 + k % 4, seed=k, curve=10.0 + k % 7)
        cv2.imwrite(str(images / f"img{k:03d}.png"), np.round(gray * 255).astype(np.uint8))
    job = root / "job.yaml"
    job.write_text(f"{STRUCTURE}\ninputs:\n  images: {images}\nstages:\n  segmentation: {{mode: otsu}}\n")
    return job


def test_segmentation_killed_at_80_percent_redoes_at_most_one_batch(seg_job, tmp_path, monkeypatch):
    begin = time.perf_counter()
    monkeypatch.setattr(stages, "_REGISTRY", registry())
    reference = Workspace(tmp_path / "ref")
    run_job(load_job(seg_job), reference)
    assert reference.stage(StageName.SEGMENTATION).read_stats()["reused_items"] == 0

    work = Workspace(tmp_path / "run")
    process = subprocess.Popen([sys.executable, "-m", "tests.seg_chain", str(seg_job), str(work.root)], cwd=REPO,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    done = 0
    while done < KILL_AT and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
        done = sum(1 for tmp in work.root.glob(".segmentation.*.tmp") for _ in tmp.glob("*.features.json"))
    process.send_signal(signal.SIGKILL)
    _, err = process.communicate()
    assert process.returncode == -signal.SIGKILL, err.decode()[-2000:]
    # Now that it is dead: the images it had finished (each one's features.json is written last).
    (killed_dir,) = work.root.glob(".segmentation.*.tmp")
    done = len(list(killed_dir.glob("*.features.json")))
    assert KILL_AT <= done < IMAGES
    assert work.partial_dir(StageName.SEGMENTATION).is_dir()

    rerun = subprocess.run([sys.executable, "-m", "tests.seg_chain", str(seg_job), str(work.root)], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    stats = work.stage(StageName.SEGMENTATION).read_stats()
    reused = stats["reused_items"]
    redone = done - reused  # finished before the kill, computed again after it
    assert 0 <= redone <= PARTIAL_BATCH and reused % PARTIAL_BATCH == 0
    assert stats["images"] == stats["computed"] == IMAGES
    assert not work.partial_dir(StageName.SEGMENTATION).exists()  # removed once the stage finished
    assert work.load_manifest()["stages"][StageName.SEGMENTATION]["state"] == "done"
    assert_same_folder(work.stage_dir(StageName.SEGMENTATION), reference.stage_dir(StageName.SEGMENTATION))
    print(f"killed with {done} of {IMAGES} images done: {reused} reused, {redone} redone, "
          f"{IMAGES - reused} segmented by the rerun; {time.perf_counter() - begin:.1f} s in all")


def _fresh_copy(workspace: DenseWorkspace, root: Path) -> DenseWorkspace:
    """A dense workspace as the dense stage's fresh folder has it before the depth maps: images and model only."""
    shutil.copytree(workspace.root, root, ignore=shutil.ignore_patterns("stereo"))
    for sub in ("depth_maps", "normal_maps"):
        (root / "stereo" / sub).mkdir(parents=True)
    return DenseWorkspace(root)


def test_depth_maps_after_a_failed_check_pass_reuse_every_finished_pass(small, tmp_path, monkeypatch):  # noqa: F811
    source: DenseWorkspace = small["workspace"]
    plans = plan_views(source.model())[0][:3]
    options = TorchDepthOptions(num_threads=1)
    reference = _fresh_copy(source, tmp_path / "ref")
    expected = torch_depth_maps(reference, plans, options)

    check_view, checked = torch_backend.check_view, []

    def check_then_fail(task: torch_backend.ViewTask) -> torch_backend.CheckOutcome:
        if checked:
            raise RuntimeError("killed in the check pass")
        checked.append(task.plan.name)
        return check_view(task)

    partial = tmp_path / "dense.partial"
    monkeypatch.setattr(torch_backend, "check_view", check_then_fail)
    with pytest.raises(RuntimeError, match="killed"):
        torch_depth_maps(_fresh_copy(source, tmp_path / "killed"), plans, options, partial)
    monkeypatch.setattr(torch_backend, "check_view", check_view)
    resumed_dir = _fresh_copy(source, tmp_path / "resumed")
    resumed = torch_depth_maps(resumed_dir, plans, options, partial)
    assert resumed.reused == len(plans) + 1  # every sweep, and the one check that finished
    assert expected.reused == 0
    assert (resumed.written, resumed.qualities, resumed.megapixels) == (expected.written, expected.qualities,
                                                                        expected.megapixels)
    assert_same_folder(resumed_dir.stereo_dir, reference.stereo_dir)


def test_projection_after_a_failure_replays_the_saved_images(mission, tmp_path, monkeypatch):  # noqa: F811
    data, _, features, _ = mission
    options = ProjectionOptions(min_length_mm=5)
    model, mesh = data / "truth", data / "truth" / "structure.ply"
    project_cracks(model, mesh, features, tmp_path / "ref", options=options)

    project_features, projected = projection.pieces.project_features, []

    def project_then_fail(*args, **kwargs) -> projection.pieces.ImageProjection:
        if len(projected) == projection.pieces.PARTIAL_BATCH + 3:
            raise RuntimeError("killed in the projection")
        projected.append(args[1]["image"])
        return project_features(*args, **kwargs)

    partial = tmp_path / "projection.partial"
    monkeypatch.setattr(projection.pieces, "project_features", project_then_fail)
    with pytest.raises(RuntimeError, match="killed"):
        project_cracks(model, mesh, features, tmp_path / "killed", options=options, partial_dir=partial)
    monkeypatch.setattr(projection.pieces, "project_features", project_features)
    project_cracks(model, mesh, features, tmp_path / "resumed", options=options, partial_dir=partial)
    stats = json.loads((tmp_path / "resumed" / "stats.json").read_text())
    assert stats["reused_items"] == projection.pieces.PARTIAL_BATCH  # the full batch; the three after it redone
    assert json.loads((tmp_path / "ref" / "stats.json").read_text())["reused_items"] == 0
    assert_same_folder(tmp_path / "resumed", tmp_path / "ref")


def test_a_partial_area_keeps_only_the_current_options(tmp_path):
    area = tmp_path / "stage.partial"
    old = PartialStore.open(area, {"threshold": 1})
    old.save({"a": {"x.txt": b"1"}})
    assert sorted(old.index()) == ["a"] and (old.index()["a"] / "x.txt").read_bytes() == b"1"
    (old.root / ".deadbeef.abc.tmp").mkdir()  # a batch a kill interrupted
    assert PartialStore.open(area, {"threshold": 1}).index().keys() == {"a"}
    assert not (old.root / ".deadbeef.abc.tmp").exists()
    new = PartialStore.open(area, {"threshold": 2})
    assert new.index() == {} and [p.name for p in area.iterdir()] == [new.root.name]
