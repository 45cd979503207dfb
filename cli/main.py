"""The ``towerscan`` command line: a thin layer over the pipeline, the stage functions and the workflows.

The library raises; only this module turns errors into exit codes: a
:class:`UserError` is one line on stderr and exit 2, a failed stage exit 1, and
``--verbose`` adds tracebacks and debug logging.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from core import __version__
from core.errors import EXIT_FAILED, EXIT_OK, StageFailed, UserError, exit_status
from core.logs import configure_console
from core.workspace import StageName, Workspace

if TYPE_CHECKING:
    from pipeline.job import JobSpec

log = logging.getLogger("towerscan.cli")

class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is a single line (and exit 2, as argparse does)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _print_table(title: str, rows: Sequence[tuple[str, str]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, show_header=False)
    table.add_column(style="bold")
    table.add_column()
    for key, value in rows:
        table.add_row(key, value)
    Console().print(table)


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan the mission of an inspection spec."""
    from flightplan.plan_stage import plan_inspection, summary_rows
    from flightplan.spec_flags import spec_from_flags

    spec_path = Path(args.spec) if args.spec else None
    spec = spec_from_flags(spec_path, args)
    plan, written = plan_inspection(spec, Path(args.output), source=str(spec_path or "flags"))
    _print_table(f"plan: {spec_path or 'flags'}", summary_rows(plan))
    for path in written:
        print(path)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Run (or resume) one job in its workspace."""
    from pipeline.chain import run_job_file

    run_job_file(Path(args.job), Path(args.workspace), rerun_from=args.rerun_from, until=args.until)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    """Render the planned mission over a scene with known cracks (images, flight log, truth)."""
    from simulator.simulate import simulate

    out = simulate(Path(args.plan), Path(args.scene), Path(args.output), video=args.video, scale=args.scale,
                   masks=args.masks, training=args.training, random_cracks=args.random_cracks,
                   max_images=args.max_images)
    print(out)
    return 0


def cmd_simulate_rig(args: argparse.Namespace) -> int:
    """Render a scene's stereo rig: a pair, chessboard calibration pairs, rig.yaml and the truth in camera frame."""
    from simulator.rig import simulate_rig

    print(simulate_rig(Path(args.scene), Path(args.output), scale=args.scale))
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Compare detected cracks with the ground truth (recall, precision, duplicates, errors)."""
    from projection.evaluate import evaluate_files

    out = Path(args.output) if args.output else None
    result = evaluate_files(Path(args.cracks), Path(args.truth), out, tolerance_mm=args.tolerance_mm)
    rows = [(key, "-" if result[key] is None else f"{result[key]:.4g}")
            for key in ("recall", "recall_all", "precision", "duplicates", "length_rel_err_mean",
                        "width_rel_err_mean", "localization_mm_mean")]
    _print_table(f"evaluate: {args.cracks}", rows)
    return 0


def cmd_reconstruct(args: argparse.Namespace) -> int:
    """Reconstruct images (or a video) into a workspace: frames, SfM and georegistration, dense, mesh."""
    from core.yamlio import read_yaml
    from pipeline.commands import reconstruct

    structure = None
    if args.structure:
        data, _ = read_yaml(Path(args.structure))
        structure = data.get("structure", data) if isinstance(data, dict) else None
    manifest = reconstruct([Path(p) for p in args.images], Path(args.workspace), structure=structure,
                           camera=args.camera, flight_log=Path(args.flight_log) if args.flight_log else None,
                           srt=Path(args.srt) if args.srt else None, gcp=Path(args.gcp) if args.gcp else None,
                           until=args.until)
    for name, record in manifest["stages"].items():
        print(f"{name}: {record['state']}")
    return 0


def cmd_segment(args: argparse.Namespace) -> int:
    """Find cracks in images: per image a mask, a confidence grid and width features."""
    # Only the flags given on the command line: with -w they override the job's stages.segmentation.
    flags = {key: getattr(args, key) for key in ("mode", "weights", "flip_average_above") if key in args}
    if args.workspace:
        if args.images or args.output:
            raise UserError("segment: give IMAGES and -o OUT, or -w WORKSPACE, not both")
        return _segment_workspace(Workspace(Path(args.workspace)), flags, overwrite=args.overwrite)
    if not args.images or not args.output:
        raise UserError("segment: give IMAGES and -o OUT, or -w WORKSPACE")
    from segmentation.segment import SegmentConfig, segment

    print(segment(Path(args.images), Path(args.output), SegmentConfig.model_validate(flags),
                  overwrite=args.overwrite))
    return 0


def _segment_workspace(workspace: Workspace, flags: dict[str, Any], overwrite: bool) -> int:
    """``segment -w``: the workspace's segmentation stage with the flags' options; rerun only when they changed
    (or ``--overwrite``). The job recorded in the workspace keeps the options it ran with."""
    from pipeline.chain import run_job

    job = _workspace_job(workspace)
    stage = StageName.SEGMENTATION
    job.stages[stage] = {**job.stages.get(stage, {}), **flags}
    run_job(job, workspace, rerun_from=stage if overwrite else None, until=stage)
    print(workspace.stage_dir(stage))
    return 0


def _workspace_job(workspace: Workspace) -> JobSpec:
    """The job a workspace ran, for the stage commands on it (``segment -w``, ``project``)."""
    from pipeline.job import load_job

    if not workspace.job_yaml.exists():
        raise UserError(f"{workspace.job_yaml}: not a towerscan workspace (no job.yaml); run towerscan run first")
    return load_job(workspace.job_yaml)


def cmd_evaluate_seg(args: argparse.Namespace) -> int:
    """Score segmentation outputs against truth masks or YOLO boxes (grid AP, Dice, pixel F1)."""
    from segmentation.metrics import evaluate_seg

    result = evaluate_seg(Path(args.output), Path(args.truth), tolerance_px=args.tolerance_px)

    def rows(prefix: str, values: dict) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        for key, value in values.items():
            if isinstance(value, dict):
                out += rows(f"{prefix}{key}.", value)
            elif isinstance(value, float | int) and not isinstance(value, bool):
                out.append((f"{prefix}{key}", f"{value:.4g}"))
        return out

    _print_table(f"evaluate-seg: {args.output}", rows("", result))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    """Train the grid CNN (python -m segmentation.train --help for every option)."""
    from segmentation.train import main as train_main

    train_main(args.train_args)
    return 0


def cmd_project(args: argparse.Namespace) -> int:
    """Place the cracks of a workspace on its mesh, once, and measure them (projection/cracks.json)."""
    from pipeline.chain import run_job

    workspace = Workspace(Path(args.workspace))
    run_job(_workspace_job(workspace), workspace, rerun_from=StageName.PROJECTION, until=StageName.PROJECTION)
    print(workspace.cracks_json)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Write the condition report (PDF, GLB, CSV, GeoJSON) of a workspace."""
    from pipeline.commands import report_workspace

    for path in report_workspace(Path(args.workspace)):
        print(path)
    return 0


def cmd_review(args: argparse.Namespace) -> int:
    """Serve the review page of a workspace: the model, the cracks, and a decision on each into review.yaml."""
    from webreview.server import review_server

    server = review_server(Path(args.workspace), args.host, args.port)
    print(f"review: {server.url}", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("review: stopped; the decisions are in", server.session.workspace.review_yaml)
    finally:
        server.server_close()
    return 0


def _review_args(p: argparse.ArgumentParser) -> None:
    _workspace_args(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0: any free port)")


def cmd_batch(args: argparse.Namespace) -> int:
    """Run many jobs, each in BATCH/<job name>/, and summarise them."""
    from workflows.batch import run_batch, summary_rows

    jobs = [Path(p) for p in args.jobs]
    if args.executor == "ray":
        from workflows.ray_executor import run_batch_ray

        results = run_batch_ray(jobs, Path(args.workspace), address=args.address, max_parallel=args.max_parallel,
                                retries=args.retries)
    else:
        if args.address:
            raise UserError("--address is for --executor ray")
        results = run_batch(jobs, Path(args.workspace), max_parallel=args.max_parallel or 1, retries=args.retries)
    _print_table(f"batch: {args.workspace}/summary.json",
                 [(job, f"{state} (last stage {stage}, {wall}){': ' + error if error else ''}")
                  for job, state, stage, wall, error in summary_rows(results)])
    return EXIT_OK if all(r.state == "done" for r in results) else EXIT_FAILED


def cmd_demo(args: argparse.Namespace) -> int:
    """A synthetic inspection through every stage that exists."""
    from workflows.demo import run_demo

    run_demo(Path(args.workspace), scene=Path(args.scene) if args.scene else None, scale=args.scale,
             max_images=args.max_images)
    return 0


def cmd_random_scene(args: argparse.Namespace) -> int:
    """Draw a random scene (a tower section or a pier, cracks, distractors) from a seed; print the seed."""
    from simulator.random_scene import RandomSceneOptions, new_seed, write_random_scene

    seed = args.seed if args.seed is not None else new_seed()
    options = RandomSceneOptions(scale=args.scale, distractors=not args.no_distractors)
    scene = write_random_scene(Path(args.output), seed, options)
    print(f"random-scene: seed {seed}: {scene.spec.structure.type}, {len(scene.spec.cracks)} cracks "
          f"({', '.join(sorted(set(scene.crack_kinds.values())))}), {len(scene.spec.surface.marks)} marks -> "
          f"{args.output}")
    return 0


def cmd_calibrate_rig(args: argparse.Namespace) -> int:
    """Calibrate a binocular rig from chessboard pairs (PAIRS/left, PAIRS/right) into rig.yaml."""
    from stereo.calibration import CalibrationOptions, calibrate_rig, parse_board

    cols, rows = parse_board(args.board)
    options = CalibrationOptions(cols=cols, rows=rows, square_mm=args.square_mm, min_pairs=args.min_pairs,
                                 refine_intrinsics=args.refine_intrinsics)
    print(calibrate_rig(Path(args.pairs), Path(args.output), options))
    return 0


def cmd_pair(args: argparse.Namespace) -> int:
    """Measure the cracks of one binocular pair in metres (OUT/cracks.json in the left camera's frame, pair.pdf)."""
    from core.documents import read_document
    from reports.pair_pdf import write_pair_pdf
    from segmentation.segment import SegmentConfig
    from stereo.pair import CRACKS_SCHEMA, PairOptions, measure_pair

    flags = {key: getattr(args, key) for key in ("mode", "weights") if key in args}
    options = PairOptions(segment=SegmentConfig.model_validate(flags), local_planes=not args.one_plane)
    out = Path(args.output)
    cracks_json = measure_pair(Path(args.left), Path(args.right), Path(args.rig), out, options)
    print(cracks_json)
    print(write_pair_pdf(read_document(cracks_json, CRACKS_SCHEMA), Path(args.left), out / "pair.pdf"))
    return 0


Command = tuple[str, Callable[[argparse.Namespace], int], Callable[[argparse.ArgumentParser], None]]


def _plan_args(p: argparse.ArgumentParser) -> None:
    from flightplan.spec_flags import add_spec_flags

    p.add_argument("spec", nargs="?", help="inspection spec YAML (structure, camera, mission, region)")
    p.add_argument("-o", "--output", required=True, help="folder for plan.json, mission files and plan.png")
    add_spec_flags(p)


def _run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("job", help="job YAML")
    p.add_argument("-w", "--workspace", required=True, help="the job's workspace folder")
    p.add_argument("--rerun-from", metavar="STAGE", help="rerun this stage and every stage after it")
    p.add_argument("--until", metavar="STAGE", help="stop after this stage")


def _simulate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", help="plan.json written by towerscan plan")
    p.add_argument("--scene", required=True, help="scene YAML: the same structure, with surface, cracks, simulation")
    p.add_argument("-o", "--output", required=True, help="dataset folder (images/, flight_log.csv, truth)")
    p.add_argument("--video", action="store_true", help="a continuous 30 fps flight (video.mp4) instead of stills")
    p.add_argument("--scale", type=_scale, default=1.0,
                   help="scale of the pixel grid, same field of view: over 0, at most 1 (default 1)")
    p.add_argument("--masks", action="store_true", help="also write per-image crack masks in truth/masks/")
    p.add_argument("--training", action="store_true", help="cut images into labelled 341x227 training patches")
    p.add_argument("--random-cracks", type=_at_least(int, 0), default=0, metavar="N",
                   help="add N seeded random cracks")
    p.add_argument("--max-images", type=_at_least(int, 1), metavar="N", help="stop after N images or frames")


def _simulate_rig_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene YAML with a rig: block (structure, surface, cracks, simulation, rig)")
    p.add_argument("-o", "--output", required=True,
                   help="dataset folder (left/, right/, rig.yaml, calibration/, ground_truth.json)")
    p.add_argument("--scale", type=_scale, default=1.0,
                   help="scale of the pixel grid, same field of view: over 0, at most 1 (default 1)")


def _reconstruct_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", help="image folders, or one video file")
    p.add_argument("-w", "--workspace", required=True, help="the workspace folder")
    p.add_argument("--structure", help="a YAML with the structure (a spec or job YAML, or the section alone)")
    p.add_argument("--camera", help="camera preset name, where EXIF is not enough")
    p.add_argument("--flight-log", help="flight log CSV (image,time_utc,lat,lon,alt_m,yaw_deg,gimbal_pitch_deg)")
    p.add_argument("--srt", help="DJI .SRT subtitle sidecar of the video")
    p.add_argument("--gcp", help="ground control points, ODM gcp_list.txt")
    p.add_argument("--until", metavar="STAGE", help="stop after this stage")


def parse_flip_gate(text: str) -> float | None:
    """``--flip-average-above`` (here and in the benchmarks): a confidence from 0 to 1, or ``off`` (None).

    Over 1 is refused: no grid cell reaches it, so it would mean ``off`` without saying so."""
    if text == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan  # not a number: refused below, as a negative one is
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"expected a confidence from 0 to 1 or 'off', got {text!r}")
    return value


def _at_least(kind: type[int] | type[float], minimum: float, *, over: bool = False) -> Callable[[str], Any]:
    """An argparse type: a finite ``kind`` of ``minimum`` or more (over ``minimum`` with ``over``), so that
    ``--max-images -3`` or ``--tolerance-mm -5`` is a usage error naming the flag, not a silent nonsense run."""
    noun = "a whole number" if kind is int else "a number"
    bound = f"over {minimum:g}" if over else f"of {minimum:g} or more"

    def parse(text: str) -> int | float:
        try:
            value = kind(text)
        except ValueError:
            value = math.nan  # not a number: refused below, as one out of range is
        if not (math.isfinite(value) and (value > minimum if over else value >= minimum)):
            raise argparse.ArgumentTypeError(f"expected {noun} {bound}, got {text!r}")
        return value

    return parse


def _segment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="?", help="an image folder (or one image)")
    p.add_argument("-o", "--output", help="output folder")
    p.add_argument("-w", "--workspace", help="segment a job workspace's selected frames instead (the flags "
                                             "below override its job's stages.segmentation options)")
    p.add_argument("--mode", choices=["cnn", "otsu"], default=argparse.SUPPRESS,
                   help="cnn (default) or the Otsu baseline")
    p.add_argument("--weights", default=argparse.SUPPRESS, help="checkpoint to use (default: the shipped CPU model)")
    p.add_argument("--overwrite", action="store_true",
                   help="recompute images whose outputs exist (-w: rerun the stage even when it is up to date)")
    p.add_argument("--flip-average-above", type=parse_flip_gate, default=argparse.SUPPRESS, metavar="CONF",
                   help="patches whose CNN grid reaches confidence CONF get the mean grid of the patch and its "
                        "flips (default 0.1; 0: every patch, 4x the network's time; off: never)")


def _evaluate_seg_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("output", help="folder written by towerscan segment")
    p.add_argument("--truth", required=True, help="folder of <stem>.png masks or <stem>.txt YOLO boxes")
    p.add_argument("--tolerance-px", type=_at_least(float, 0), default=2.0, help="pixel tolerance of the tolerant F1")


def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("train_args", nargs=argparse.REMAINDER, help="arguments of python -m segmentation.train")


def _evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cracks", help="cracks.json to evaluate")
    p.add_argument("--truth", required=True, help="ground_truth.json of the simulated mission")
    p.add_argument("-o", "--output", help="evaluation.json to write (default: beside CRACKS.json)")
    p.add_argument("--tolerance-mm", type=_at_least(float, 0, over=True),
                   help="matching distance (default: 3 GSD, at least 5 mm)")


def _workspace_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-w", "--workspace", required=True, help="the job's workspace folder")


def _batch_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("jobs", nargs="+", metavar="JOB.yaml", help="job YAML files (names must be unique)")
    p.add_argument("-w", "--workspace", required=True, help="batch folder: one workspace per job + summary.json")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: processes on this machine (default); ray: one Ray task per stage (docs/cluster.md)")
    p.add_argument("--address", metavar="ADDR",
                   help="with --executor ray: the cluster to join (HOST:PORT or ray://HOST:PORT); "
                        "default: a local Ray instance bound to 127.0.0.1")
    p.add_argument("--max-parallel", type=_at_least(int, 1), metavar="N",
                   help="jobs at a time (default 1 locally; every job on Ray, which queues tasks by resources)")
    p.add_argument("--retries", type=_at_least(int, 0), default=2, metavar="N",
                   help="retries of a transient failure (default 2)")


def _demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", help="simulator scene YAML (default: the packaged tower_section)")
    p.add_argument("-w", "--workspace", default="demo", help="demo folder (default: ./demo)")
    p.add_argument("--scale", type=_scale, default=0.5,
                   help="scale of the simulated images: over 0, at most 1 (default 0.5)")
    p.add_argument("--max-images", type=_at_least(int, 1), metavar="N", help="simulate only the first N images")


def _scale(text: str) -> float:
    """``--scale``: a fraction of the camera's pixel grid, over 0 and at most 1."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a scale over 0 and at most 1, got {text!r}")
    return value


def _calibrate_rig_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("pairs", help="folder with left/ and right/: chessboard images, the same stems in both")
    p.add_argument("--board", required=True, metavar="COLSxROWS", help="the board's inner corners, e.g. 9x6")
    p.add_argument("--square-mm", type=_at_least(float, 0, over=True), required=True, help="side of a square, mm")
    p.add_argument("-o", "--output", required=True, help="rig.yaml to write")
    p.add_argument("--min-pairs", type=_at_least(int, 3), default=5, metavar="N",
                   help="fewest pairs with the board found in both images (default 5)")
    p.add_argument("--refine-intrinsics", action="store_true",
                   help="refine both cameras' intrinsics with R, t (default: each camera's own calibration kept)")


def _pair_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("left", help="the left image")
    p.add_argument("right", help="the right image")
    p.add_argument("--rig", required=True, help="rig.yaml of towerscan calibrate-rig (or of simulate-rig)")
    p.add_argument("-o", "--output", required=True, help="folder for cracks.json and pair.pdf")
    p.add_argument("--mode", choices=["cnn", "otsu"], default=argparse.SUPPRESS,
                   help="segmentation: cnn (default) or the Otsu baseline")
    p.add_argument("--weights", default=argparse.SUPPRESS, help="checkpoint to use (default: the shipped CPU model)")
    p.add_argument("--one-plane", action="store_true",
                   help="project every crack onto the global plane (default: local planes along each crack)")


def _random_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, help="scene YAML to write")
    p.add_argument("--seed", type=int, help="the scene's seed (default: a new one, printed)")
    p.add_argument("--scale", type=_scale, default=0.5,
                   help="the --scale the scene will be simulated at; its GSD is drawn for it (default 0.5)")
    p.add_argument("--no-distractors", action="store_true", help="no paint, streaks, cables, bolts or openings")


COMMANDS: list[Command] = [
    ("plan", cmd_plan, _plan_args),
    ("run", cmd_run, _run_args),
    ("simulate", cmd_simulate, _simulate_args),
    ("simulate-rig", cmd_simulate_rig, _simulate_rig_args),
    ("reconstruct", cmd_reconstruct, _reconstruct_args),
    ("segment", cmd_segment, _segment_args),
    ("evaluate-seg", cmd_evaluate_seg, _evaluate_seg_args),
    ("train", cmd_train, _train_args),
    ("project", cmd_project, _workspace_args),
    ("evaluate", cmd_evaluate, _evaluate_args),
    ("report", cmd_report, _workspace_args),
    ("review", cmd_review, _review_args),
    ("batch", cmd_batch, _batch_args),
    ("demo", cmd_demo, _demo_args),
    ("random-scene", cmd_random_scene, _random_scene_args),
    ("calibrate-rig", cmd_calibrate_rig, _calibrate_rig_args),
    ("pair", cmd_pair, _pair_args),
]


def build_parser() -> argparse.ArgumentParser:
    """The parser with every command (``towerscan --help`` lists them)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="debug logging and tracebacks")
    parser = _Parser(prog="towerscan", parents=[common],
                     description="UAV inspection of tall concrete structures: plan, reconstruct, find and "
                                 "measure cracks, report.")
    parser.add_argument("--version", action="version", version=f"towerscan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, func, add_args in COMMANDS:
        doc = (func.__doc__ or "").strip().splitlines()[0]
        command = sub.add_parser(name, parents=[common], help=doc, description=doc)
        add_args(command)
        command.set_defaults(func=func)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``towerscan`` console script."""
    args = build_parser().parse_args(argv)
    verbose = getattr(args, "verbose", False)
    configure_console(verbose)
    try:
        return args.func(args)
    except (UserError, StageFailed, OSError, KeyboardInterrupt) as err:
        if verbose and not isinstance(err, UserError | KeyboardInterrupt):
            traceback.print_exc()
        code, line = exit_status(err)
        print(line, file=sys.stderr)
        return code
