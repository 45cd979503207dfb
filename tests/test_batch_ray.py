"""`towerscan batch --executor ray`: a real local Ray instance gives the local executor's outputs.

Three tiny jobs (two good, one with a corrupt image folder) run once with the local
executor and once on Ray; the summaries must agree row for row and the outputs be the
same results (:mod:`tests.outputs`: ``cracks.json`` to 1e-6, the same report files;
single-threaded COLMAP makes every stage repeatable). On Ray the CNN job's segmentation
fans out as Ray tasks of four images. Ray's scratch folder and ``HOME`` (it writes ``~/.ray/auth_token``)
are in pytest's temporary folder.

A second local instance, started once in this process with one logical GPU and 4 GiB of memory to reserve,
runs stage-like tasks that fan out GPU tasks, as segmentation and torch dense do, and chunked-SfM-like tasks
that fan out bands asking for memory: they must finish (they deadlocked while a stage task held the GPU, or
could while stage tasks held the memory).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

# Before Ray is imported (it reads this once): the instance this module starts in-process binds to 127.0.0.1,
# as the one the command line starts does (docs/cluster.md, Security).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'towerscan[cluster]')")

from core.errors import EXIT_FAILED, EXIT_TRANSIENT, EXIT_USAGE, UserError, is_transient  # noqa: E402
from core.fanout import fan_out, ray_resources  # noqa: E402
from flightplan.plan import write_plan  # noqa: E402  (after the skip: nothing to import without Ray)
from flightplan.planner import make_plan  # noqa: E402
from flightplan.spec import load_inspection_spec  # noqa: E402
from simulator.simulate import simulate  # noqa: E402
from tests.contracts import assert_conforms  # noqa: E402
from tests.fixtures import STRUCTURE, TOWER  # noqa: E402
from tests.outputs import assert_same_results  # noqa: E402
from workflows.batch import JobResult, run_batch  # noqa: E402
from workflows.ray_executor import run_batch_ray, stage_resources, task_failure  # noqa: E402


@pytest.fixture(scope="module")
def jobs(tmp_path_factory) -> list[Path]:
    """tower_cnn (the shipped CNN), tower_otsu (the same images, copied; Otsu baseline) and broken.

    Both good jobs run every stage; the CNN job without depth maps (``dense: {enabled: false}``, its
    fast mode, meshing the fitted structure), the Otsu job with them, its views fanned out as Ray
    tasks. Torch and Poisson get one thread: their sums follow the thread count, which differs
    between a 1-CPU Ray task and a local job.
    """
    root = tmp_path_factory.mktemp("rayjobs")
    plan = make_plan(load_inspection_spec(TOWER))
    plan = replace(plan, waypoints=[replace(wp, shots=min(wp.shots, 1)) for wp in plan.waypoints])
    # 12 images at scale 0.2 is about the least SfM still registers (at 0.15 no pair starts a model).
    flight = simulate(write_plan(plan, root / "plan.json"), TOWER, root / "data", scale=0.2, max_images=12)
    copy = root / "copy"
    shutil.copytree(flight / "images", copy)
    corrupt = root / "corrupt"
    corrupt.mkdir()
    for index in range(5):
        (corrupt / f"{index:04d}_1.jpg").write_bytes(b"\xff\xd8 not really a jpeg " * 10)
    log = f"  flight_log: {flight / 'flight_log.csv'}\n"
    fast = "stages:\n  dense: {enabled: false}\n  sfm: {num_threads: 1}\n"
    dense = "stages:\n  dense: {num_threads: 1}\n  mesh: {num_threads: 1}\n  sfm: {num_threads: 1}\n"
    texts = {"tower_cnn": f"{STRUCTURE}\ninputs:\n  images: {flight / 'images'}\n{log}{fast}"
                          "  segmentation: {images_per_task: 4}\n",
             "tower_otsu": f"{STRUCTURE}\ninputs:\n  images: {copy}\n{log}{dense}  segmentation: {{mode: otsu}}\n",
             "broken": f"{STRUCTURE}\ninputs:\n  images: {corrupt}\n"}
    paths = []
    for name, text in texts.items():
        path = root / f"{name}.yaml"
        path.write_text(text)
        paths.append(path)
    return paths


def ray_home(tmp_path_factory: pytest.TempPathFactory, patch: pytest.MonkeyPatch, name: str) -> Path:
    """A short scratch folder (Ray's socket paths must stay under 107 characters), made HOME through ``patch``
    for a Ray started here: no usage reports, no cluster address from the environment."""
    scratch = tmp_path_factory.mktemp(name)
    patch.setenv("HOME", str(scratch))
    patch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    patch.delenv("RAY_ADDRESS", raising=False)
    return scratch


@pytest.fixture
def ray_scratch(tmp_path_factory, monkeypatch) -> Path:
    """:func:`ray_home` for one test."""
    return ray_home(tmp_path_factory, monkeypatch, "ray")


def test_ray_batch_matches_the_local_batch(jobs, tmp_path, ray_scratch):
    local = run_batch(jobs, tmp_path / "local", max_parallel=2, retries=0)
    # The Ray side through the command line, in a fresh interpreter: it starts its own local instance
    # (scratch and HOME in the temporary folder) and must bind it to the loopback interface.
    env = {**os.environ, "HOME": str(ray_scratch), "RAY_TMPDIR": str(ray_scratch), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    command = [sys.executable, "-m", "cli", "batch", *map(str, jobs), "-w", str(tmp_path / "onray"),
               "--executor", "ray", "--retries", "0"]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 1, result.stderr[-3000:]  # one job failed
    assert "Ray: local instance, node 127.0.0.1" in result.stderr, result.stderr[-3000:]
    assert "broken" in result.stderr
    assert (ray_scratch / ".ray").is_dir()  # Ray's auth token went to the scratch HOME, not the user's
    assert (ray_scratch / "ray").is_dir()  # and its session to the scratch folder
    on_ray = [JobResult(**row) for row in json.loads((tmp_path / "onray" / "summary.json").read_text())["jobs"]]

    assert_conforms(tmp_path / "onray" / "summary.json")
    summary = {row["job"]: row for row in json.loads((tmp_path / "onray" / "summary.json").read_text())["jobs"]}
    assert [r.job for r in on_ray] == [r.job for r in local] == list(summary)
    for mine, theirs in zip(on_ray, local, strict=True):
        assert (mine.state, mine.last_stage, mine.error) == (theirs.state, theirs.last_stage, theirs.error)
        assert summary[mine.job]["state"] == mine.state
    assert summary["tower_cnn"]["state"] == summary["tower_otsu"]["state"] == "done"
    assert summary["broken"]["state"] == "failed"
    assert "usable" in summary["broken"]["error"] or "corrupt" in summary["broken"]["error"]
    assert set(summary["tower_cnn"]["timings_s"]) >= {"frames", "sfm", "segmentation"}

    for name in ("tower_cnn", "tower_otsu"):
        mine, theirs = tmp_path / "onray" / name, tmp_path / "local" / name
        manifest = json.loads((mine / "manifest.json").read_text())
        assert all(record["state"] == "done" for record in manifest["stages"].values())
        assert list(manifest["stages"]) == list(json.loads((theirs / "manifest.json").read_text())["stages"])
        assert_same_results(mine, theirs, list(manifest["stages"]))
    # Numbers to compare: at 2.4 mm a pixel the cracks (0.2-1.5 mm) are below the CNN's reach and
    # the joint-line filter removes the joint, but the Otsu baseline reports its many dark specks.
    assert json.loads((tmp_path / "onray" / "tower_otsu" / "projection" / "cracks.json").read_text())["cracks"]
    # 12 images, 4 a task: the CNN job's images went out as three Ray tasks of their own; the Otsu job's
    # depth maps as a task per view and pass.
    assert "segment: 3 Ray tasks" in (tmp_path / "onray" / "tower_cnn" / "logs" / "segmentation.log").read_text()
    dense_log = (tmp_path / "onray" / "tower_otsu" / "logs" / "dense.log").read_text()
    assert "depth-sweep:" in dense_log and "depth-check:" in dense_log
    assert json.loads((tmp_path / "onray" / "tower_otsu" / "dense" / "stats.json").read_text())["points"] > 1000


def test_resource_hints_only_where_the_cluster_has_them():
    cpu_only = {"CPU": 2.0, "memory": 4 * 2**30}
    assert stage_resources("segmentation", cpu_only) == {"num_cpus": 1}
    assert stage_resources("sfm", cpu_only) == {"num_cpus": 1, "memory": 2 * 2**30}
    assert ray_resources(cpu_only, num_gpus=1.0) == {"num_cpus": 1}  # no GPU to wait for: runs on a CPU
    with_gpu = {"CPU": 16.0, "GPU": 1.0, "memory": 64 * 2**30}
    # The GPU stages' tasks hold no GPU while their fanned-out tasks, which ask for one, run.
    assert stage_resources("segmentation", with_gpu) == {"num_cpus": 1}
    assert stage_resources("dense", with_gpu) == {"num_cpus": 1, "memory": 4 * 2**30}
    assert ray_resources(with_gpu, num_gpus=1.0) == {"num_cpus": 1, "num_gpus": 1.0}
    assert ray_resources({"CPU": 4.0, "GPU": 0.5}, num_gpus=1.0)["num_gpus"] == 0.5  # no more than there is
    # A chunked SfM's task holds no memory while its bands, which ask for theirs, run; an unchunked one holds it.
    assert stage_resources("sfm", with_gpu, {"chunk_height_m": 10.0}) == {"num_cpus": 1}
    assert stage_resources("sfm", with_gpu, {"matching": "spatial"}) == {"num_cpus": 1, "memory": 4 * 2**30}


def test_ray_task_failures_read_as_the_exit_code_table_says():
    lost = task_failure("dense", ray.exceptions.WorkerCrashedError())
    assert lost == (EXIT_TRANSIENT, "towerscan: stage dense failed: Ray task lost (WorkerCrashedError) "
                                    "(details in the workspace's logs/)")
    raised = ray.exceptions.RayTaskError("run_stage", "Traceback ...", ImportError("no module named torch"))
    code, line = task_failure("segmentation", raised)
    assert code == EXIT_FAILED and line.startswith("towerscan: stage segmentation failed: in its Ray worker: ")
    full = ray.exceptions.RayTaskError("run_stage", "Traceback ...", OSError(errno.ENOSPC, "No space", "/w/x.png"))
    assert task_failure("segmentation", full) == (EXIT_USAGE, "towerscan: stage segmentation failed: disk full "
                                                              "writing /w/x.png")


def test_bad_job_is_reported_before_ray_starts(tmp_path, ray_scratch):
    bad = tmp_path / "bad.yaml"
    bad.write_text("structure: [not, a, mapping]\n")
    with pytest.raises(UserError):
        run_batch_ray([bad], tmp_path / "batch", num_cpus=1, temp_dir=ray_scratch / "t")
    assert not ray.is_initialized()


def test_address_is_for_the_ray_executor(jobs, tmp_path, capsys):
    from cli.main import main

    assert main(["batch", str(jobs[0]), "-w", str(tmp_path / "b"), "--address", "127.0.0.1:6379"]) == 2
    assert "--address is for --executor ray" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()  # refused before anything ran


@pytest.fixture(scope="module")
def one_gpu_ray(tmp_path_factory) -> Iterator[dict[str, float]]:
    """A local Ray instance of 2 CPUs and 1 GPU, for this module's tests that use Ray in this process (started
    once: it takes seconds). The GPU is a logical resource: Ray schedules by it, no GPU need be there. Its tests
    come last in the module: test_bad_job_is_reported_before_ray_starts needs no Ray running."""
    with pytest.MonkeyPatch.context() as patch:
        scratch = ray_home(tmp_path_factory, patch, "ray1gpu")
        ray.init(num_cpus=2, num_gpus=1, _memory=4 * 2**30, include_dashboard=False, _temp_dir=str(scratch / "t"),
                 log_to_driver=False)
        # The tasks below are this module's functions, sent by value: by name, every new worker would import
        # this module and all it imports (the simulator, the planner), seconds each on a busy machine.
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
        try:
            yield ray.cluster_resources()
        finally:
            ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
            ray.shutdown()


def gpu_item(index: int) -> tuple[int, list[int]]:
    """A fanned-out task of :func:`gpu_stage`: its item and the GPUs Ray gave it."""
    return index, [int(gpu) for gpu in ray.get_gpu_ids()]


def gpu_stage(items: int) -> list[tuple[int, list[int]]]:
    """A stage task that fans its work out as tasks asking for a GPU each, as segmentation and torch dense do."""
    return fan_out(gpu_item, range(items), num_gpus=1.0, name="gpu-item")


def test_gpu_stages_finish_on_a_one_gpu_cluster(one_gpu_ray):
    assert one_gpu_ray["GPU"] == 1
    stage = ray.remote(gpu_stage)
    begin = time.perf_counter()
    # Two jobs' GPU stages at once, with the stage tasks' own resources, and a stage of one item (which still goes
    # out as a task of its own, so that it holds the GPU it uses).
    tasks = [stage.options(**stage_resources(name, one_gpu_ray)).remote(items)
             for name, items in (("segmentation", 3), ("dense", 2), ("segmentation", 1))]
    results = ray.get(tasks, timeout=60)
    print(f"three GPU stages on one GPU: {time.perf_counter() - begin:.1f} s")
    assert results == [[(0, [0]), (1, [0]), (2, [0])], [(0, [0]), (1, [0])], [(0, [0])]]


def band_item(index: int) -> int:
    """A band of :func:`chunked_sfm_stage`."""
    return index


def chunked_sfm_stage(bands: int) -> list[int]:
    """A chunked SfM's stage task: its bands go out as tasks that each ask for memory, as map_chunks' do."""
    return fan_out(band_item, range(bands), memory_bytes=3 * 2**30, name="band")


def test_chunked_sfm_stages_finish_on_a_cluster_with_little_memory(one_gpu_ray):
    # 4 GiB to reserve: a band asks for 2 (half the cluster's, the cap), and so would each stage task if it held
    # the 4-GiB hint. Two such stage tasks would then hold it all, and no band would start.
    assert one_gpu_ray["memory"] == 4 * 2**30
    stage = ray.remote(chunked_sfm_stage)
    options = stage_resources("sfm", one_gpu_ray, {"chunk_height_m": 10.0})
    assert "memory" not in options
    begin = time.perf_counter()
    results = ray.get([stage.options(**options).remote(3) for _ in range(2)], timeout=60)
    print(f"two chunked SfM stages on 4 GiB: {time.perf_counter() - begin:.1f} s")
    assert results == [[0, 1, 2], [0, 1, 2]]


def end_worker() -> None:
    """End this process at once, without a word, as the out-of-memory killer does."""
    os._exit(1)


def test_a_lost_worker_is_a_transient_failure(one_gpu_ray):
    with pytest.raises(ray.exceptions.RayError) as lost:
        ray.get(ray.remote(end_worker).options(max_retries=0).remote(), timeout=60)
    code, line = task_failure("sfm", lost.value)
    assert code == EXIT_TRANSIENT and is_transient(code)
    assert line.startswith("towerscan: stage sfm failed: Ray task lost (")
