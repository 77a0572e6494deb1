#!/usr/bin/env python3
"""`imsl blobs` against scikit-image's `blob_log`, measured in the same run.

On scikit-image's Hubble deep field (872x1000) and on a 640x480 frame rendered by `imsl render`
(the turntable), with `blob_log`'s parameters max_sigma=30, num_sigma=10, threshold=0.1 (imsl's
defaults): the median time of scikit-image's `blob_log` (grayscale image already in memory), of
imsl's default (fast) detector and of `--exact` (detection only, `imsl blobs --repeat N`), their
ratios (also of the least times), whether the exact blobs are scikit-image's, and the recall
and precision of the fast detector against the exact one. Prints the machine's load.

Usage: benches/blobs_vs_skimage.py [--imsl PATH] [--runs N]
(default PATH: target/release/imsl, built with `cargo build --release -p imsl` if missing;
scikit-image is installed with pip into target/blobs-bench-venv if it is not importable.)
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "target", "blobs-bench-venv")


def ensure_skimage():
    """Re-runs this script inside a venv with scikit-image if it cannot be imported here."""
    try:
        import skimage  # noqa: F401
        return
    except ImportError:
        pass
    python = os.path.join(VENV, "bin", "python")
    if os.environ.get("BLOBS_BENCH_IN_VENV"):
        sys.exit("scikit-image is still missing in " + VENV)
    if not os.path.exists(python):
        print("installing scikit-image into " + VENV, file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", VENV], check=True)
    subprocess.run([python, "-m", "pip", "install", "-q", "scikit-image"], check=True)
    env = dict(os.environ, BLOBS_BENCH_IN_VENV="1")
    os.execve(python, [python] + sys.argv, env)


def imsl_time(imsl, image, runs, exact):
    """Median and least detection time (ms) of `imsl blobs` and its blobs as (x, y, sigma)
    tuples."""
    args = [imsl, "blobs", image, "--json", "--repeat", str(runs)]
    if exact:
        args.append("--exact")
    out = subprocess.run(args, check=True, capture_output=True, text=True)
    line = [l for l in out.stderr.splitlines() if l.startswith("detection")][-1]
    median = float(line.split("median ")[1].split(" ms")[0])
    least = float(line.split("least ")[1].split(" ms")[0])
    blobs = [(b["x"], b["y"], round(b["sigma"], 4)) for b in json.loads(out.stdout)]
    return (median, least), blobs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--imsl", default=os.path.join(ROOT, "target", "release", "imsl"))
    ap.add_argument("--runs", type=int, default=5, help="runs per timing (median)")
    args = ap.parse_args()
    ensure_skimage()
    import numpy as np
    import skimage
    from skimage import color, data, feature, io

    if not os.path.exists(args.imsl):
        subprocess.run(["cargo", "build", "--release", "-p", "imsl"], cwd=ROOT, check=True)
    tmp = tempfile.mkdtemp(prefix="imsl-blobs-bench-")
    hubble = os.path.join(tmp, "hubble.png")
    io.imsave(hubble, data.hubble_deep_field(), check_contrast=False)
    frame = os.path.join(tmp, "turntable-640x480.png")
    subprocess.run([args.imsl, "render", "--world", "turntable", "--action", "1", "--out", frame],
                   check=True, capture_output=True)

    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(f"machine: {os.cpu_count()} CPUs, load average {' '.join(load)} at the start; "
          f"scikit-image {skimage.__version__}, numpy {np.__version__}; imsl {args.imsl}")
    rows = []
    for name, path in [("Hubble deep field 872x1000", hubble), ("turntable frame 640x480", frame)]:
        img = io.imread(path)
        gray = color.rgb2gray(img[..., :3]) if img.ndim == 3 else img / 255.0
        times, sk = [], None
        for _ in range(max(1, min(args.runs, 3))):
            t = time.perf_counter()
            sk = feature.blob_log(gray, max_sigma=30, num_sigma=10, threshold=0.1)
            times.append((time.perf_counter() - t) * 1e3)
        t_sk = (statistics.median(times), min(times))
        t_exact, exact = imsl_time(args.imsl, path, args.runs, exact=True)
        t_fast, fast = imsl_time(args.imsl, path, max(args.runs, 20), exact=False)
        sk_set = {(float(c), float(r), round(float(s), 4)) for r, c, s in sk}
        ex_set, fa_set = set(exact), set(fast)
        same_pos = len(ex_set & sk_set)
        tp = len(ex_set & fa_set)
        rows.append((name, t_sk, t_exact, t_fast, len(sk), len(exact), same_pos,
                     tp / max(len(ex_set), 1), tp / max(len(fa_set), 1)))
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(f"load average {' '.join(load)} at the end")
    print()
    print("Median times (least in brackets, the ratios of the least times after them; on a "
          "loaded machine the least are the less disturbed figures):")
    print()
    print("| image | scikit-image blob_log | imsl --exact | ratio | imsl (fast, default) | ratio "
          "| blobs skimage / exact (same pixel) | fast recall / precision vs exact |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, t_sk, t_ex, t_fa, n_sk, n_ex, same, rec, prec in rows:
        print(f"| {name} | {t_sk[0]:.0f} ms ({t_sk[1]:.0f}) | {t_ex[0]:.1f} ms ({t_ex[1]:.1f}) "
              f"| {t_sk[0] / t_ex[0]:.1f}x ({t_sk[1] / t_ex[1]:.1f}x) "
              f"| {t_fa[0]:.2f} ms ({t_fa[1]:.2f}) | {t_sk[0] / t_fa[0]:.0f}x "
              f"({t_sk[1] / t_fa[1]:.0f}x) | {n_sk} / {n_ex} ({same}) | {rec:.4f} / {prec:.4f} |")


if __name__ == "__main__":
    main()
