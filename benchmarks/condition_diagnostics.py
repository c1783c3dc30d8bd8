"""Why a method's error changes with the condition: ORB's own tracking diagnostics per condition
on the same routes (paired by the synthetic world's route key), from a results folder.

    python benchmarks/condition_diagnostics.py --results results [--method orb] [--out FILE.md]

Per condition: sequences, NR, median over sequences of ORB's mean RANSAC inliers per frame,
tracked fraction, track losses and re-initialisations (status.json ``info``); then, per pair of
conditions, the paired (same route) median difference of the inliers and of the tracked fraction
with the share of routes where it drops. Image-level features (keypoints, KLT survival, track
length per condition) are in the realism report (``vobench synth --report``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def load(results: Path, method: str) -> list:
    rows = []
    for path in sorted((results / method).glob("*/status.json")):
        st = json.loads(path.read_text())
        info = st.get("info") or {}
        flags = st.get("flags") or {}
        rows.append({"sequence": st.get("sequence"), "condition": st.get("condition"), "route": flags.get("route"),
                     "rainy_night": bool(flags.get("night") and flags.get("rain")), "status": st.get("status"),
                     "inliers": info.get("mean_inliers"),
                     "tracked": st.get("fraction_tracked", info.get("fraction_tracked")),
                     "losses": info.get("losses"), "reinit": info.get("reinitialisations")})
    return rows


def _median(values) -> float:
    v = [float(x) for x in values if x is not None]
    return float(np.median(v)) if v else float("nan")


def report(rows: list, method: str) -> str:
    conds = [c for c in ("day", "rain", "night") if any(r["condition"] == c for r in rows)]
    out = [f"**{method}: tracking diagnostics per condition** (medians over sequences; status.json info)", "",
           "| condition | n | NR | mean inliers | tracked fraction | losses | re-inits |",
           "|---|---|---|---|---|---|---|"]
    for c in conds:
        sel = [r for r in rows if r["condition"] == c]
        nr = sum(r["status"] == "NR" for r in sel)
        out.append(f"| {c} | {len(sel)} | {nr} | {_median(r['inliers'] for r in sel):.0f} | "
                   f"{_median(r['tracked'] for r in sel):.2f} | {_median(r['losses'] for r in sel):.1f} | "
                   f"{_median(r['reinit'] for r in sel):.1f} |")
    by_route = {}
    for r in rows:
        if r["route"] is not None:
            by_route.setdefault(r["route"], {})[r["condition"]] = r
    out += ["", "**paired by route** (same route under both conditions; median of B - A, share of routes where B < A)",
            "", "| B - A | routes | inliers | inliers lower | tracked fraction | tracked lower |",
            "|---|---|---|---|---|---|"]
    for a, b in (("day", "rain"), ("day", "night"), ("rain", "night")):
        pairs = [(v[a], v[b]) for v in by_route.values() if a in v and b in v]
        if not pairs:
            continue
        di = [pb["inliers"] - pa["inliers"] for pa, pb in pairs
              if pa["inliers"] is not None and pb["inliers"] is not None]
        dt = [pb["tracked"] - pa["tracked"] for pa, pb in pairs
              if pa["tracked"] is not None and pb["tracked"] is not None]
        out.append(f"| {b} - {a} | {len(pairs)} | {_median(di):+.0f} | "
                   f"{np.mean(np.array(di) < 0) if di else float('nan'):.2f} | "
                   f"{_median(dt):+.3f} | {np.mean(np.array(dt) < 0) if dt else float('nan'):.2f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--method", default="orb")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    text = report(load(args.results, args.method), args.method)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
