"""runs.md from run.sh's output folder: per seed the LiDAR's error, run time and verdict."""

import json
import re
import statistics
import sys
from pathlib import Path

from soac.calibration import calibration_from
from soac.evaluate import calibration_errors
from soac.log import read_log

out = Path(sys.argv[1])
rows, rot, tr = [], [], []
for res in sorted(out.glob("result_seed*.json")):
    seed = res.stem.removeprefix("result_seed")
    log = read_log(out / f"p{seed}", time_bound_s=0.0)
    _, gt = calibration_from("ground-truth", log)
    _, prior = calibration_from("prior", log)
    _, est = calibration_from(res, log)
    e = calibration_errors(est, gt, log.reference)["velodyne"]
    p = calibration_errors(prior, gt, log.reference)["velodyne"]
    data = json.loads(res.read_text())
    q = data["sensors"]["velodyne"]["quality"]
    wall = re.search(r"Elapsed \(wall clock\) time.*: (\S+)", (out / f"time_seed{seed}.log").read_text())
    rows.append(f"| {seed} | {p.rotation_deg:.2f}° / {p.translation_cm:.1f} cm | "
                f"{e.rotation_deg:.3f}° / {e.translation_cm:.2f} cm | {data['runtime_s']:.0f} s "
                f"({wall.group(1) if wall else '?'} wall) | {q.get('verdict')} |")
    rot.append(e.rotation_deg)
    tr.append(e.translation_cm)
print("| seed | prior error | LiDAR error | run time | verdict |")
print("| --- | --- | --- | --- | --- |")
print("\n".join(rows))
if rot:
    print(f"\nMedian LiDAR error over {len(rot)} seeds: {statistics.median(rot):.3f}° / "
          f"{statistics.median(tr):.2f} cm (the paper's SOAC on KITTI-360, Tab. 3: 0.3° / 7.8 cm).")
