"""Benchmark: the whole chain on random scenes nobody tuned on (issue 22); median and worst of each figure.

usage: python tests/benchmarks/bench_random_scenes.py [OUT.json] [-n 12] [--seeds S,S,...] [--scale 0.5]
       [--gsd-mm LO,HI] [-w WORK] [--max-parallel N] [--executor local|ray] [--address ADDR] [--no-distractors]
       [--ablations all|NAME,NAME...] [--reuse --rerun-from STAGE]

Every run draws ``-n`` new seeds (printed first) unless ``--seeds`` names them; a scene is
reproduced by its seed alone. Each scene is planned and simulated here, then all jobs run
as one batch (``workflows.batch``; ``--executor ray`` for a cluster), and each workspace is
scored against its truth. Prints a row per scene and the median and worst of each figure;
writes the JSON (``random_scenes.json`` in WORK as well). ``--ablations`` adds a row per
heuristic turned off (``workflows.random_bench.ABLATIONS``), rerun on the baseline's
reconstruction of every scene: the median and worst of each figure without it. ``--reuse``
takes the scenes and finished stages already in WORK (``-w``): with ``--rerun-from STAGE`` the
current code is rerun from that stage on each of them, a row beside the stored baseline (a
change of code judged on the very same scenes, without simulating or reconstructing again).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from simulator.random_scene import RandomSceneOptions, new_seed
from workflows.random_bench import ABLATIONS, CRACK_FIGURES, SCENE_FIGURES, run_random_benchmark

COLUMNS = {"recall": "recall", "precision": "prec", "duplicates_resolvable": "dup", "length_rel_err_mean": "len_err",
           "width_rel_err_mean": "wid_err", "localization_mm_mean": "loc_mm", "distractors_reported": "distr",
           "along_joint_found": "joint_fd", "max_width_err": "maxw_err", "mean_width_err": "meanw_err",
           "width_over_1_5x": "w>1.5x", "class_right": "class_ok", "class_above_unresolved": "cls>unres",
           "below_resolution_right": "below_ok"}


def _cell(value: float | int | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def main(argv: list[str] | None = None) -> int:
    """Draw or take the seeds, run the benchmark, print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=Path("bench_random_scenes.json"))
    parser.add_argument("-n", "--scenes", type=int, default=12)
    parser.add_argument("--seeds", type=lambda text: [int(s) for s in text.split(",")], default=None)
    parser.add_argument("--scale", type=float, default=0.5)
    parser.add_argument("--gsd-mm", type=lambda text: tuple(float(v) for v in text.split(",")), default=None,
                        help="range the scenes' GSD is drawn from (default: RandomSceneOptions.gsd_mm)")
    parser.add_argument("-w", "--work", type=Path, default=None)
    parser.add_argument("--max-parallel", type=int, default=1)
    parser.add_argument("--executor", choices=["local", "ray"], default="local")
    parser.add_argument("--address", default=None)
    parser.add_argument("--no-distractors", action="store_true")
    parser.add_argument("--ablations", default="", help="all, or names from ABLATIONS separated by commas")
    parser.add_argument("--reuse", action="store_true", help="take the scenes and stages already in WORK")
    parser.add_argument("--rerun-from", choices=["segmentation", "projection"], default=None)
    args = parser.parse_args(argv)
    if args.reuse and not args.work:
        parser.error("--reuse needs -w WORK")
    names = list(ABLATIONS) if args.ablations == "all" else [n for n in args.ablations.split(",") if n]
    unknown = [n for n in names if n not in ABLATIONS]
    if unknown:
        parser.error(f"unknown ablation {unknown[0]!r} (known: {', '.join(ABLATIONS)})")
    if args.seeds:
        seeds = args.seeds
    elif args.reuse:  # the scenes already in WORK, not new ones
        seeds = sorted(int(p.name.removeprefix("seed-")) for p in (args.work / "scenes").glob("seed-*"))
    else:
        seeds = [new_seed() for _ in range(args.scenes)]
    print("seeds: " + ",".join(str(s) for s in seeds), flush=True)
    options = RandomSceneOptions(scale=args.scale, distractors=not args.no_distractors,
                                 **({"gsd_mm": args.gsd_mm} if args.gsd_mm else {}))
    with tempfile.TemporaryDirectory(prefix="bench_random_") as scratch:
        work = args.work or Path(scratch)
        document = run_random_benchmark(seeds, work, options, max_parallel=args.max_parallel,
                                        executor=args.executor, address=args.address,
                                        ablations={n: ABLATIONS[n] for n in names}, reuse=args.reuse,
                                        rerun_from=args.rerun_from)
    print(f"\n{'seed':>11} {'state':<7}" + "".join(f"{COLUMNS[k]:>9}" for k in SCENE_FIGURES) + "  kinds")
    for row in document["scenes"]:
        kinds = " ".join(sorted(set(row["kinds"].values())))
        print(f"{row['seed']:>11} {row['state']:<7}" + "".join(f"{_cell(row.get(k)):>9}" for k in SCENE_FIGURES)
              + f"  {kinds}")
    for statistic in ("median", "worst"):
        print(f"{statistic:>11} {'':<7}" + "".join(f"{_cell(document['summary'][k][statistic]):>9}"
                                                   for k in SCENE_FIGURES))
    if document["ablations"]:
        print(f"\n{'ablation (median / worst)':<30}" + "".join(f"{COLUMNS[k]:>13}" for k in SCENE_FIGURES))
        for name, summary in [("baseline", document["summary"]),
                              *((n, a["summary"]) for n, a in document["ablations"].items())]:
            print(f"{name:<30}" + "".join(f"{_cell(summary[k]['median']) + '/' + _cell(summary[k]['worst']):>13}"
                                          for k in SCENE_FIGURES))
    print(f"\n{'per crack, all scenes':<30}" + "".join(f"{name:>14}" for name in CRACK_FIGURES))
    for name, pooled in [("baseline", document["cracks"]),
                         *((n, a["cracks"]) for n, a in document["ablations"].items())]:
        print(f"{name:<30}" + "".join(f"{_cell(pooled[k]):>14}" for k in CRACK_FIGURES))
    print(f"\n{'max-width error by its px':<30}" + "".join(f"{'<= ' + _cell(b['upper_px']) + ' px':>16}"
                                                         for b in document["width_error_by_band"]))
    for name, bands in [("baseline", document["width_error_by_band"]),
                        *((n, a["width_error_by_band"]) for n, a in document["ablations"].items())]:
        print(f"{name:<30}" + "".join(f"{_cell(b['sigma']) + ' (' + str(b['cracks']) + ')':>16}" for b in bands))
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
