"""The bad-input corpus: every input an audit fed towerscan, small and generated here, and what it must answer.

Each case runs one command in-process (``cli.main.main``) and expects either exit code 2 with one line on stderr
that names the file or flag and the problem, or, where going on is right (one bad image among good ones), exit 0
and a WARNING naming the file. Never a traceback. ``pytest -s tests/test_bad_inputs.py`` prints the table
(case, exit code, line) at the end. The YAML bomb's memory is measured in a child process, whose peak RSS
``getrusage(RUSAGE_CHILDREN)`` reads.
"""

from __future__ import annotations

import errno
import os
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import piexif
import pytest
from PIL import Image

from cli.main import main
from core.errors import UserError
from core.yamlio import MAX_YAML_BYTES, read_yaml
from tests.fixtures import REPO, SCENES

GOOD_SPEC = """\
structure:
  type: cylinder
  base_radius_m: 1.75
  height_m: 3.0
camera: {sensor_width_mm: 6.17, sensor_height_mm: 4.63, width_px: 2000, height_px: 1500, focal_mm: 4.5}
mission:
  standoff_m: 0.7
  overlap: 0.6
region:
  azimuth_deg: [0, 60]
  height_m: [0.9, 2.1]
"""

ROWS: list[tuple[str, int, str]] = []
"""(case, exit code, the line that counts) of every case run, printed as the table at the end."""


@pytest.fixture(scope="module", autouse=True)
def _print_table() -> Iterator[None]:
    yield
    width = max((len(case) for case, _, _ in ROWS), default=4)
    print(f"\n{'case':{width}}  exit  line")
    for case, code, line in ROWS:
        print(f"{case:{width}}  {code:>4}  {line}")


def billion_laughs(levels: int = 9) -> str:
    """Nested aliases, each level ten of the one below: under 1 kB that expands to 10^levels nodes."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, levels + 1)]
    return "\n".join([*lines, f"structure: *a{levels}"]) + "\n"


def write_image(path: Path, width: int = 320, height: int = 240, seed: int = 0, exif: bool = True) -> Path:
    """A textured JPEG; with ``exif`` it carries a GPS position, as a drone's does."""
    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.random.default_rng(seed).integers(0, 255, (height, width, 3), dtype=np.uint8)
    extra = {}
    if exif:
        gps = {piexif.GPSIFD.GPSLatitudeRef: b"N", piexif.GPSIFD.GPSLatitude: ((32, 1), (59, 1), (seed, 1)),
               piexif.GPSIFD.GPSLongitudeRef: b"E", piexif.GPSIFD.GPSLongitude: ((112, 1), (31, 1), (0, 1)),
               piexif.GPSIFD.GPSAltitudeRef: 0, piexif.GPSIFD.GPSAltitude: (150, 1)}
        extra["exif"] = piexif.dump({"GPS": gps})
    Image.fromarray(pixels).save(path, quality=90, **extra)
    return path


def huge_png(path: Path, width: int = 40_000, height: int = 20_000) -> Path:
    """A PNG of a few bytes whose header claims ``width`` x ``height`` (800 MP): decoding it would allocate 2.4 GB."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))
    return path


@dataclass(frozen=True)
class Outcome:
    code: int
    err: str

    @property
    def lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> Outcome:
    """``towerscan ARGV`` in-process: its exit code (argparse's SystemExit included) and its stderr."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as stop:
        code = int(stop.code or 0)
    return Outcome(code, capsys.readouterr().err)


def assert_refused(case: str, outcome: Outcome, *words: str) -> None:
    """Exit 2, one line on stderr, the words in it, no traceback."""
    assert "Traceback" not in outcome.err, outcome.err
    errors = [line for line in outcome.lines if "error" in line]
    ROWS.append((case, outcome.code, errors[-1] if errors else outcome.err.strip()))
    assert outcome.code == 2, outcome.err
    assert len(errors) == 1, outcome.err
    for word in words:
        assert word in errors[0], errors[0]


def assert_warned(case: str, outcome: Outcome, *words: str) -> None:
    """Exit 0 and a WARNING line holding the words (the command went on, as it should), no traceback."""
    assert "Traceback" not in outcome.err, outcome.err
    warnings = [line for line in outcome.lines if line.startswith("WARNING") and all(w in line for w in words)]
    ROWS.append((case, outcome.code, warnings[0] if warnings else outcome.err.strip()[-200:]))
    assert outcome.code == 0, outcome.err
    assert warnings, outcome.err


# --- YAML: typos, units, aliases, tags, limits, paths --------------------------------------------------------

YAML_CASES = {
    # case: (spec text or a function of the folder writing it, words of the one line)
    "yaml: key typo": (GOOD_SPEC.replace("standoff_m", "standof_m"), ["spec.yaml:7:", "mission.standof_m",
                                                                        "unknown key"]),
    "yaml: unit in a number": (GOOD_SPEC.replace("0.7", "70 cm"), ["spec.yaml:7:", "mission.standoff_m",
                                                                    "valid number"]),
    "yaml: key at the wrong level": (GOOD_SPEC.replace("  overlap", "overlap"), ["spec.yaml:8:", "overlap",
                                                                                 "unknown key"]),
    "yaml: unclosed bracket": (GOOD_SPEC.replace("[0, 60]", "[0, 60"), ["spec.yaml:", "invalid YAML"]),
    "yaml: nested aliases (bomb)": (billion_laughs(), ["spec.yaml:", "aliases repeat more than"]),
    "yaml: recursive alias": ("structure: &s [1, *s]\n", ["spec.yaml:1:", "recursive"]),
    "yaml: !!python/object tag": ("structure: !!python/object/apply:os.system [echo hi]\n",
                                  ["spec.yaml:1:", "python/object"]),
    "yaml: over the size limit": ("x: " + "a" * MAX_YAML_BYTES + "\n", ["spec.yaml", "too large"]),
    "yaml: not text": ("\udcff", ["spec.yaml", "not UTF-8"]),
    "yaml: a list at the top": ("- structure\n- camera\n", ["spec.yaml", "mapping"]),
}


@pytest.mark.parametrize("case", list(YAML_CASES))
def test_a_bad_spec_is_one_line_exit_2(case, tmp_path, capsys):
    text, words = YAML_CASES[case]
    spec = tmp_path / "spec.yaml"
    spec.write_bytes(text.encode("utf-8", "surrogateescape"))
    assert_refused(case, run_cli(capsys, "plan", spec, "-o", tmp_path / "plan"), *words)
    assert not (tmp_path / "plan").exists()


def test_a_spec_without_a_camera_is_planned_with_a_warning_naming_the_preset(tmp_path, capsys):
    # CONTRACTS.md keeps every section but the structure optional: going on is right, silently is not.
    spec = tmp_path / "spec.yaml"
    spec.write_text("\n".join(line for line in GOOD_SPEC.splitlines() if not line.startswith("camera")))
    assert main(["plan", str(spec), "-o", str(tmp_path / "p")]) == 0
    warning = next(line for line in capsys.readouterr().err.splitlines() if "camera: not given" in line)
    assert "WARNING" in warning and "seed002_apsc_85mm" in warning and "images at GSD" in warning
    ROWS.append(("yaml: no camera", 0, warning))


def test_the_yaml_bomb_is_refused_at_once_in_little_memory(tmp_path):
    """``towerscan plan BOMB.yaml`` grew past 9 GB in two minutes; now a second and the interpreter's own memory."""
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(billion_laughs())
    begin = time.perf_counter()
    with pytest.raises(UserError, match="aliases repeat"):
        read_yaml(bomb)
    assert time.perf_counter() - begin < 1.0
    # A fresh parent whose only child is the command: RUSAGE_CHILDREN is then that command's peak RSS alone.
    measure = ("import resource, subprocess, sys; "
               "done = subprocess.run([sys.executable, '-m', 'cli', 'plan', sys.argv[1], '-o', sys.argv[2]], "
               "capture_output=True, text=True); "
               "sys.stderr.write(done.stderr); "
               "print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    result = subprocess.run([sys.executable, "-c", measure, str(bomb), str(tmp_path / "out")], capture_output=True,
                            text=True, timeout=60, cwd=REPO)
    code, peak_kb = map(int, result.stdout.split())
    ROWS.append(("yaml: bomb, subprocess (peak RSS)", code, f"{result.stderr.strip()} [{peak_kb / 1024:.0f} MB]"))
    assert code == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "aliases repeat" in result.stderr
    assert peak_kb / 1024 < 200, f"peak RSS {peak_kb / 1024:.0f} MB"
    assert not (tmp_path / "out").exists()


JOB_CASES = {
    "job: name escapes the batch folder": ("name: ../../elsewhere\ninputs: {images: imgs}\n",
                                           ["job.yaml:1:", "name", "pattern"]),
    "job: images path outside, missing": ("inputs: {images: ../../no/such/folder}\n",
                                          ["job.yaml:1:", "inputs.images", "does not exist"]),
    "job: unknown stage": ("inputs: {images: imgs}\nstages: {frame: {}}\n", ["job.yaml:2:", "unknown stage"]),
}


@pytest.mark.parametrize("case", list(JOB_CASES))
def test_a_bad_job_is_one_line_exit_2(case, tmp_path, capsys):
    text, words = JOB_CASES[case]
    (tmp_path / "imgs").mkdir()
    job = tmp_path / "job.yaml"
    job.write_text(text)
    assert_refused(case, run_cli(capsys, "run", job, "-w", tmp_path / "work"), *words)


# --- Images: one bad file among good ones is skipped with a WARNING; the pixel limit -------------------------

def _corrupt(folder: Path) -> Path:
    path = folder / "IMG_9.jpg"
    path.write_bytes(b"\xff\xd8\xff\xe0" + np.random.default_rng(9).bytes(2000))  # a JPEG marker, then noise
    return path


def _truncated(folder: Path) -> Path:
    path = write_image(folder / "IMG_9.jpg", seed=9)
    path.write_bytes(path.read_bytes()[:1500])
    return path


def _foreign(folder: Path) -> Path:
    path = folder / "IMG_9.jpg"
    path.write_text("Flight notes: battery 2 swapped at 10:42.\n")
    return path


def _dangling(folder: Path) -> Path:
    path = folder / "IMG_9.jpg"
    path.symlink_to(folder / "moved_away.jpg")
    return path


def _huge(folder: Path) -> Path:
    return huge_png(folder / "IMG_9.png")


def _mixed_size(folder: Path) -> Path:
    """A smaller shot of another camera, smoother than the others: judged against them it reads as "blurred"."""
    path = write_image(folder / "IMG_9.jpg", 256, 192, seed=9)
    cv2.imwrite(str(path), cv2.GaussianBlur(cv2.imread(str(path)), (0, 0), 2.0))
    return path


def _sixteen_bit(folder: Path) -> Path:
    path = folder / "IMG_9.png"
    cv2.imwrite(str(path), np.random.default_rng(9).integers(0, 65535, (240, 320), dtype=np.uint16))
    return path


def _alpha(folder: Path) -> Path:
    path = folder / "IMG_9.png"
    Image.fromarray(np.random.default_rng(9).integers(0, 255, (240, 320, 4), dtype=np.uint8), "RGBA").save(path)
    return path


IMAGE_CASES: dict[str, tuple[Callable[[Path], Path], list[str]]] = {
    # case: (writes the odd image into the folder of good ones, words of its WARNING; None: no warning needed)
    "image: corrupt": (_corrupt, ["skipped IMG_9.jpg", "unreadable"]),
    "image: truncated JPEG": (_truncated, ["skipped IMG_9.jpg", "unreadable"]),
    "image: not an image, .jpg name": (_foreign, ["skipped IMG_9.jpg", "unreadable"]),
    "image: dangling symlink": (_dangling, ["skipped IMG_9.jpg", "broken link"]),
    "image: huge (800 MP header)": (_huge, ["skipped IMG_9.png", "too large", "TOWERSCAN_MAX_IMAGE_PIXELS"]),
    "image: mixed size": (_mixed_size, ["mixed image sizes", "256x192", "IMG_9.jpg"]),
}


def _image_folder(tmp_path: Path, exif: bool = True) -> Path:
    folder = tmp_path / "imgs"
    for seed in range(4):
        write_image(folder / f"IMG_{seed}.jpg", seed=seed, exif=exif)
    return folder


def _frames(capsys: pytest.CaptureFixture[str], folder: Path, work: Path) -> Outcome:
    return run_cli(capsys, "reconstruct", folder, "-w", work, "--until", "frames")


@pytest.mark.parametrize("case", list(IMAGE_CASES))
def test_one_bad_image_among_good_ones_is_skipped_with_a_warning(case, tmp_path, capsys):
    write_odd, words = IMAGE_CASES[case]
    folder = _image_folder(tmp_path)
    write_odd(folder)
    outcome = _frames(capsys, folder, tmp_path / "work")
    assert_warned(case, outcome, *words)
    selected = (tmp_path / "work" / "frames" / "selected.csv").read_text()
    assert ("IMG_9" in selected) == (case == "image: mixed size")  # the smaller shot is not "blurred" away


@pytest.mark.parametrize("case", ["image: 16-bit grey PNG", "image: RGBA PNG"])
def test_16_bit_and_alpha_images_are_read(case, tmp_path, capsys):
    folder = _image_folder(tmp_path)
    (_sixteen_bit if "16" in case else _alpha)(folder)
    outcome = _frames(capsys, folder, tmp_path / "work")
    ROWS.append((case, outcome.code, "(read; no warning about it)"))
    assert outcome.code == 0 and "IMG_9" not in outcome.err, outcome.err
    assert "IMG_9.png" in (tmp_path / "work" / "frames" / "selected.csv").read_text()


def test_images_without_exif_warn_that_there_is_no_georegistration(tmp_path, capsys):
    outcome = _frames(capsys, _image_folder(tmp_path, exif=False), tmp_path / "work")
    assert_warned("image: no EXIF (no GPS)", outcome, "none of the 4 images has a GPS position",
                  "not be georegistered")


def test_too_few_usable_images_is_one_line_exit_2(tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    huge_png(folder / "a.png")
    _foreign(folder)
    assert_refused("image: none usable", _frames(capsys, folder, tmp_path / "work"), str(folder),
                   "0 usable image(s) of 2")


def test_the_pixel_limit_is_configurable(tmp_path, capsys, monkeypatch):
    folder = _image_folder(tmp_path)
    monkeypatch.setenv("TOWERSCAN_MAX_IMAGE_PIXELS", "50000")  # under 320 x 240: every image over it
    assert_refused("env: pixel limit under the images", _frames(capsys, folder, tmp_path / "w1"), "usable", "too large")
    monkeypatch.setenv("TOWERSCAN_MAX_IMAGE_PIXELS", "many")
    assert_refused("env: TOWERSCAN_MAX_IMAGE_PIXELS=many", _frames(capsys, folder, tmp_path / "w2"),
                   "TOWERSCAN_MAX_IMAGE_PIXELS", "'many'")


def test_segment_refuses_a_huge_image_naming_it(tmp_path, capsys):
    image = huge_png(tmp_path / "huge.png")
    assert_refused("segment: huge image", run_cli(capsys, "segment", image, "-o", tmp_path / "out", "--mode", "otsu"),
                   str(image), "too large")


# --- Workspaces: corrupted, read-only, full, a file in the way ----------------------------------------------

@pytest.fixture
def job(tmp_path: Path) -> Path:
    folder = _image_folder(tmp_path)
    path = tmp_path / "job.yaml"
    path.write_text(f"inputs: {{images: {folder}}}\n")
    return path


@pytest.mark.parametrize(("case", "manifest", "words"), [
    ("workspace: manifest not JSON", "{\"schema\": \"towerscan", ["manifest.json", "unreadable manifest"]),
    ("workspace: manifest a JSON list", "[1, 2]", ["manifest.json", "not a towerscan manifest"]),
])
def test_a_corrupted_workspace_is_one_line_exit_2(case, manifest, words, job, tmp_path, capsys):
    work = tmp_path / "work"
    work.mkdir()
    (work / "manifest.json").write_text(manifest)
    assert_refused(case, run_cli(capsys, "run", job, "-w", work, "--until", "frames"), *words)
    assert (work / "manifest.json").read_text() == manifest  # left as it was, for the user to look at


def _make_read_only(folder: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``chmod 555``; where the tests run as root, which file modes do not stop, the refusal is what the kernel
    would answer anyone else: mkdir and mkstemp inside the folder raise EACCES."""
    folder.chmod(0o555)
    if os.geteuid() != 0:
        return
    inside = folder.resolve()
    real_mkdir, real_mkstemp = Path.mkdir, tempfile.mkstemp

    def refuse(path: Path) -> None:
        if Path(path).resolve().is_relative_to(inside):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))

    def mkdir(self: Path, *args, **kwargs) -> None:
        if not self.exists():
            refuse(self)
        real_mkdir(self, *args, **kwargs)

    def mkstemp(*args, dir: Path | None = None, **kwargs):  # noqa: A002 - tempfile's own keyword
        refuse(Path(dir))
        return real_mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing"])
def test_a_read_only_workspace_is_one_line_exit_2(existing, job, tmp_path, capsys, monkeypatch):
    parent = tmp_path / "ro"
    parent.mkdir()
    work = parent / "work"
    if existing:
        assert run_cli(capsys, "run", job, "-w", work, "--until", "frames").code == 0
        manifest = (work / "manifest.json").read_text()
    _make_read_only(work if existing else parent, monkeypatch)
    try:
        outcome = run_cli(capsys, "run", job, "-w", work, "--rerun-from", "frames", "--until", "frames")
    finally:
        (work if existing else parent).chmod(0o755)
    assert_refused(f"workspace: read-only ({'existing' if existing else 'new'})", outcome, str(work),
                   "permission denied")
    if existing:
        assert (work / "manifest.json").read_text() == manifest


def test_a_full_disk_is_one_line_exit_2_and_keeps_what_was_written(tmp_path, capsys, monkeypatch):
    spec = tmp_path / "spec.yaml"
    spec.write_text(GOOD_SPEC)
    out = tmp_path / "plan"
    assert run_cli(capsys, "plan", spec, "-o", out).code == 0
    before = (out / "plan.json").read_bytes()

    def full(self: Path, data: bytes) -> int:
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_bytes", full)
    assert_refused("workspace: disk full", run_cli(capsys, "plan", spec, "--standoff", "0.9", "-o", out), "disk full")
    assert (out / "plan.json").read_bytes() == before
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize("command", ["batch", "run", "reconstruct"])
def test_a_file_where_the_workspace_goes_is_one_line_exit_2(command, job, tmp_path, capsys):
    in_the_way = tmp_path / "notes.txt"
    in_the_way.write_text("keep me\n")
    source = {"batch": job, "run": job, "reconstruct": tmp_path / "imgs"}[command]
    outcome = run_cli(capsys, command, source, "-w", in_the_way)
    assert_refused(f"{command} -w FILE", outcome, str(in_the_way))
    assert in_the_way.read_text() == "keep me\n"


# --- Flags ---------------------------------------------------------------------------------------------------

FLAG_CASES = {
    "demo --scale 0": (["demo", "--scale", "0"], "--scale"),
    "demo --scale -1": (["demo", "--scale", "-1"], "--scale"),
    "simulate --scale 0": (["simulate", "plan.json", "--scene", SCENES / "tower_section.yaml", "-o", "sim",
                            "--scale", "0"], "--scale"),
    "simulate --max-images -3": (["simulate", "plan.json", "--scene", SCENES / "tower_section.yaml", "-o", "sim",
                                  "--max-images", "-3"], "--max-images"),
    "simulate --random-cracks -1": (["simulate", "plan.json", "--scene", SCENES / "tower_section.yaml", "-o", "sim",
                                     "--random-cracks", "-1"], "--random-cracks"),
    "evaluate --tolerance-mm -5": (["evaluate", "cracks.json", "--truth", "truth.json", "--tolerance-mm", "-5"],
                                   "--tolerance-mm"),
    "segment --flip-average-above 7": (["segment", "imgs", "-o", "out", "--flip-average-above", "7"],
                                       "--flip-average-above"),
    "batch --max-parallel 0": (["batch", "job.yaml", "-w", "b", "--max-parallel", "0"], "--max-parallel"),
    "batch --retries -1": (["batch", "job.yaml", "-w", "b", "--retries", "-1"], "--retries"),
    "plan --standoff -2": (["plan", "--type", "cylinder", "--height", "30", "--radius", "2", "--camera", "dji_mavic3",
                            "--standoff", "-2", "-o", "p"], "--standoff"),
    "run, unknown flag": (["run", "job.yaml", "-w", "w", "--reruns-from", "sfm"], "--reruns-from"),
}


@pytest.mark.parametrize("case", list(FLAG_CASES))
def test_a_bad_flag_is_one_line_exit_2_naming_it(case, tmp_path, capsys, monkeypatch):
    argv, flag = FLAG_CASES[case]
    monkeypatch.chdir(tmp_path)
    assert_refused(case, run_cli(capsys, *argv), flag)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # refused before anything was written
