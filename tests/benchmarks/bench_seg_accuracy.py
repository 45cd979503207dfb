"""Accuracy of the shipped grid CNN chain (the figures in segmentation/weights/MODEL_CARD.md).

- CrackForest (all images; never trained on): pixel P/R/F1 strict and with 2-px
  tolerance, counts summed over the set; grid AP against mask-derived labels; the
  Otsu-only baseline beside it.
- Quay-wall test split (seed 0, 6:2:2 per site, as training used): grid AP and Dice
  against box-derived labels.
- Optional simulator patches (``--sim ROOT`` with images/ and masks/): its test split.
- Optional simulated mission (``--sim-mission SCENE.yaml``; issue #6): the scene's plan,
  ``--sim-images`` stops spread evenly over the mission (one shot each), rendered at
  ``--sim-scale`` with truth masks, joint masks and true widths
  (``simulator.joint_masks``); CNN and Otsu scored for grid AP, Dice, pixel F1,
  joint false cracks per 10 images and width error (px) on 2–10 px cracks.
  ``--sim-width-scale F`` multiplies every crack width of the scene by F (the tower
  scene's 0.2–1.5 mm cracks are 0.4–3 px at its 0.48 mm GSD, mostly below the 2–10 px
  range of the width criterion). ``--sim-only`` skips the CrackForest and quay-wall rows.

usage: python tests/benchmarks/bench_seg_accuracy.py [OUT.json] [--data /work/shared/data] [--sim ROOT]
       [--sim-mission SCENE.yaml [--sim-scale 1.0] [--sim-images 24] [--sim-width-scale 1.0] [--sim-only]]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from cli.main import parse_flip_gate
from core.atomic import write_json_atomic
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from segmentation.data import mask_samples, split, yolo_samples
from segmentation.metrics import evaluate_seg
from segmentation.segment import SegmentConfig, segment
from simulator.joint_masks import write_seg_truth
from simulator.simulate import simulate


def score(images: list[Path], truth: dict[str, Path], mode: str, tmp: Path, base: SegmentConfig) -> dict:
    """Segment ``images`` and score them against truth files (linked into one folder by stem)."""
    truth_dir = tmp / f"truth_{mode}"
    truth_dir.mkdir()
    for stem, path in truth.items():
        os.symlink(path, truth_dir / f"{stem}{path.suffix}")
    out = segment(images, tmp / f"out_{mode}", base.model_copy(update={"mode": mode}), progress=False)
    r = evaluate_seg(out, truth_dir)
    r.pop("per_image")
    return r


def real_data_rows(data: Path, tmp: Path, base: SegmentConfig) -> dict:
    """The CrackForest (CNN and Otsu) and quay-wall test rows."""
    result = {}
    cfd = data / "crackforest"
    cfd_images = sorted((cfd / "images").glob("*.jpg"))
    for mode in ("cnn", "otsu"):
        sub = tmp / f"cfd_{mode}"
        sub.mkdir()
        result[f"crackforest_{mode}"] = score(
            cfd_images, {p.stem: cfd / "masks" / f"{p.stem}.png" for p in cfd_images}, mode, sub, base
        )
    quay = [s for site in ("h1", "k1") for s in yolo_samples(data / "quaywall" / site)]
    test = split(quay, seed=0)["test"]
    sub = tmp / "quay"
    sub.mkdir()
    result["quaywall_test"] = score([s.image for s in test], {s.image.stem: s.boxes for s in test}, "cnn", sub, base)
    result["quaywall_test"]["sites"] = sorted({s.source for s in test})
    return result


def _scaled_scene(scene: Path, factor: float, tmp: Path) -> Path:
    """The scene with every crack width (main path and branches) multiplied by ``factor``."""
    if factor == 1.0:
        return scene
    data = yaml.safe_load(scene.read_text())

    def scaled(w: float | list[float]) -> float | list[float]:
        return [v * factor for v in w] if isinstance(w, list) else w * factor

    for crack in data.get("cracks", []):
        crack["width_mm"] = scaled(crack["width_mm"])
        for branch in crack.get("branches", []):
            branch["width_mm"] = scaled(branch["width_mm"])
    path = tmp / f"{scene.stem}_w{factor:g}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def sim_mission(scene: Path, scale: float, n_images: int, width_scale: float, tmp: Path,
                base: SegmentConfig) -> dict:
    """Simulate ``n_images`` stops of the scene's mission, segment them (CNN, Otsu), score against the full truth."""
    name, scene = str(scene), _scaled_scene(scene, width_scale, tmp)
    plan = make_plan(load_inspection_spec(scene))
    stops = [wp for wp in plan.waypoints if wp.shots]
    # Spread over the whole mission (every column and row), not its first columns only.
    keep = {stops[int(i)].id for i in np.unique(np.round(np.linspace(0, len(stops) - 1, min(n_images, len(stops)))))}
    plan = replace(plan, waypoints=[replace(wp, shots=1) for wp in plan.waypoints if wp.id in keep])
    t0 = time.monotonic()
    data = simulate(write_plan(plan, tmp / "plan.json"), scene, tmp / "data", scale=scale, masks=True)
    write_seg_truth(data, scene)
    timings = {"simulate_s": round(time.monotonic() - t0, 1)}
    widths = [w for f in (data / "truth" / "widths").glob("*.json")
              for line in json.loads(f.read_text())["lines"] for w in line["width_px"]]
    info = {"scene": name, "scale": scale, "width_scale": width_scale, "images": len(keep),
            "gsd_mm": json.loads((data / "ground_truth.json").read_text())["gsd_mm"],
            "true_width_px": {"p5": round(float(np.percentile(widths, 5)), 3),
                              "median": round(float(np.median(widths)), 3),
                              "p95": round(float(np.percentile(widths, 95)), 3)} if widths else None}
    rows = {}
    for mode in ("cnn", "otsu"):
        t0 = time.monotonic()
        out = segment(data / "images", tmp / f"sim_out_{mode}", base.model_copy(update={"mode": mode}),
                      progress=False)
        timings[f"segment_{mode}_s"] = round(time.monotonic() - t0, 1)
        r = evaluate_seg(out, data / "truth" / "masks")  # joints/ and widths/ beside masks/
        r.pop("per_image")
        rows[mode] = {**info, **r}
    for row in rows.values():
        row["timings"] = timings
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?", type=Path, default=Path("bench_seg_accuracy.json"))
    ap.add_argument("--data", type=Path, default=Path("/work/shared/data"))
    ap.add_argument("--sim", type=Path)
    ap.add_argument("--sim-mission", type=Path, help="scene YAML: simulate its mission and score on it")
    ap.add_argument("--sim-scale", type=float, default=1.0, help="pixel grid scale of the simulated images")
    ap.add_argument("--sim-images", type=int, default=24, help="stops of the mission to simulate (one shot each)")
    ap.add_argument("--sim-width-scale", type=float, default=1.0, help="multiply every crack width of the scene")
    ap.add_argument("--sim-only", action="store_true", help="only the --sim/--sim-mission rows")
    ap.add_argument("--weights", type=Path, default=None, help="grid CNN weights (default: the shipped ones)")
    ap.add_argument("--flip-average-above", type=parse_flip_gate, default=argparse.SUPPRESS,
                    help="gate of the flip average: a confidence (0: every patch) or 'off'; default the stage's")
    args = ap.parse_args()
    options = {"weights": args.weights} if args.weights else {}
    if "flip_average_above" in args:
        options["flip_average_above"] = args.flip_average_above
    base = SegmentConfig(**options)
    result = {}
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        if args.sim_mission:
            sub = tmp / "mission"
            sub.mkdir()
            rows = sim_mission(args.sim_mission, args.sim_scale, args.sim_images, args.sim_width_scale, sub, base)
            suffix = "" if args.sim_width_scale == 1.0 else f"_w{args.sim_width_scale:g}"
            for mode, row in rows.items():
                result[f"sim_mission{suffix}_{mode}"] = row
        if not args.sim_only:
            result.update(real_data_rows(args.data, tmp, base))
        if args.sim:
            test = split(mask_samples(args.sim), seed=0)["test"]
            sub = tmp / "sim"
            sub.mkdir()
            result["sim_test"] = score([s.image for s in test], {s.image.stem: s.mask for s in test}, "cnn", sub, base)
    print(json.dumps(result, indent=1))
    write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
