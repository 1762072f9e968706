"""Split of callgrind Ir over the window 0.5 s -> 2.5 s simulated (the difference of two runs of
tools/callgrind_loop.sh). usage: OUT=/tmp/cg python tools/callgrind_split.py LABEL ..."""

import os
import re
import subprocess
import sys

OUT = os.environ.get("OUT", "/tmp")
PAT = {
    "controller C++ (RtiController prepare+feedback)": [
        r"pcnmpc::RtiController::prepare\(",
        r"pcnmpc::RtiController::feedback\(",
    ],
    "filter C++ (Eskf updates)": [
        r"pcnmpc::Eskf::update_gyro\(",
        r"pcnmpc::Eskf::update_accel\(",
        r"pcnmpc::Eskf::update_marker\(",
    ],
    "physics (mj_step)": [r":mj_step "],
    "IPPE (OpenCV solvePnPGeneric / C++ ippe_square)": [
        r"cv::solvePnPGeneric\(",
        r"pcnmpc::ippe_square\(",
    ],
    "pose C++ (refine_pose, measure)": [r"CameraModel::refine_pose\(", r"CameraModel::measure\("],
    "projection C++ (visible_marker_corners)": [r"pcnmpc::visible_marker_corners\("],
    "reference C++ (hermite_sample)": [r"pcnmpc::hermite_sample\("],
}


def parse(f):
    out = subprocess.run(
        ["callgrind_annotate", "--inclusive=yes", "--threshold=100", f],
        capture_output=True,
        text=True,
    ).stdout
    tot = int(re.search(r"([\d,]+) \(100.0%\)\s+PROGRAM TOTALS", out).group(1).replace(",", ""))
    res = {}
    for name, pats in PAT.items():
        s = 0
        for p in pats:
            for line in out.splitlines():
                if re.search(p, line) and "'2" not in line.split("(")[0]:
                    s += int(line.split()[0].replace(",", ""))
                    break
        res[name] = s
    return tot, res


for who in sys.argv[1:]:
    t0, r0 = parse(f"{OUT}/cg.{who}.0.5.out")
    t1, r1 = parse(f"{OUT}/cg.{who}.2.5.out")
    tot = t1 - t0
    print(f"== {who}: {tot / 1e6:,.0f} M Ir for 2 s simulated")
    rest = tot
    for k in PAT:
        d = r1[k] - r0[k]
        rest -= d
        print(f"   {k:50s} {d / 1e6:8,.0f} M  {100 * d / tot:5.1f} %")
    print(f"   {'Python and the rest':50s} {rest / 1e6:8,.0f} M  {100 * rest / tot:5.1f} %")


def objects(f):
    out = subprocess.run(
        ["callgrind_annotate", "--threshold=100", f], capture_output=True, text=True
    ).stdout
    agg = {}
    for line in out.splitlines():
        m = re.match(r"\s*([\d,]+) \([^)]*\)\s+\S.*\[(.+)\]\s*$", line)
        if not m:
            continue
        obj = m.group(2)
        key = (
            "pcnmpc _core (C++)"
            if "_core.cpython" in obj
            else "OpenCV (cv2)"
            if "cv2" in obj or "opencv" in obj
            else "MuJoCo"
            if "mujoco" in obj
            else "numpy/scipy"
            if ("numpy" in obj or "scipy" in obj)
            else "Python interpreter"
            if "python3" in obj or "libpython" in obj
            else "libc/libm/other"
        )
        agg[key] = agg.get(key, 0) + int(m.group(1).replace(",", ""))
    return agg


print("-- exclusive Ir by library, 2 s window")
for who in sys.argv[1:]:
    a0, a1 = objects(f"{OUT}/cg.{who}.0.5.out"), objects(f"{OUT}/cg.{who}.2.5.out")
    print(
        who, {k: f"{(a1.get(k, 0) - a0.get(k, 0)) / 1e6:,.0f} M" for k in sorted(set(a0) | set(a1))}
    )
