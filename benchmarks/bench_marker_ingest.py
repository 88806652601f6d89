"""Speed of marker-capture ingest: the pillow recording (../shared/captures/qualisys_pillow) end to end,
against fitting every frame of the recording (the baseline, extrapolated from a stretch fitted in the same
process). Prints the stages' times and the ratio.

    /work/venv/bin/python benchmarks/bench_marker_ingest.py [--shared DIR] [--baseline-frames 200]
"""
from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared")
    ap.add_argument("--baseline-frames", type=int, default=200)
    args = ap.parse_args()
    rec = args.shared / "captures" / "qualisys_pillow"
    if not (rec / "recording.tsv").is_file():
        print(f"the pillow recording is not in {rec}: nothing to measure")
        return 1
    logging.disable(logging.WARNING)
    from grasplib.hand import load_hand
    from grasplib.params import DEFAULT
    from ingest import ingest_capture
    from ingest.markers import PointFitter, calibrate, calibration_frames, read_markerset, read_qualisys_tsv

    markerset = ROOT / "datasets" / "qualisys_pillow" / "markers.toml"
    hand = load_hand()
    t = time.perf_counter()
    data = read_qualisys_tsv(rec / "recording.tsv", DEFAULT.marker_resolution)
    t_read = time.perf_counter() - t
    ms = read_markerset(markerset, hand)
    Y = data.positions[:, [data.index(n) for n in ms.hand_names]]
    seen = np.isfinite(Y[..., 0])
    t = time.perf_counter()
    cal = calibrate(PointFitter(hand, ms.hand, DEFAULT, rate=data.rate), Y, seen,
                    calibration_frames(seen, DEFAULT.marker_calibration_frames))
    t_cal = time.perf_counter() - t
    fitter = PointFitter(hand, cal.markers, DEFAULT, scale=cal.scale, rate=data.rate)
    t = time.perf_counter()
    fitter.fit_sequence(Y, seen, range(1000, 1000 + args.baseline_frames))
    per_frame = (time.perf_counter() - t) / args.baseline_frames
    with tempfile.TemporaryDirectory() as tmp:
        t, c = time.perf_counter(), time.process_time()
        rep = ingest_capture(rec / "recording.tsv", rec / "pillow_small.stl", Path(tmp) / "lib", units="m",
                             markerset=markerset)
        t_all, c_all = time.perf_counter() - t, time.process_time() - c
    n = rep.count("ingested") - 3  # hand, scaled hand, object
    every = per_frame * data.n_frames
    print(f"read TSV ({data.n_frames} frames, {len(data.names)} markers): {t_read:.2f} s")
    print(f"calibration ({len(cal.frames)} frames jointly; scale {cal.scale:.3f}): {t_cal:.2f} s")
    print(f"sequential fit: {per_frame * 1000:.1f} ms a frame")
    print(f"ingest end to end: {t_all:.1f} s ({c_all:.1f} s CPU), {n} grasp records")
    print(f"baseline, every frame fitted: ~{every:.0f} s (+ calibration)")
    print(f"ratio baseline / ingest: {every / t_all:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
