#!/usr/bin/env python3
"""onnxruntime's time on the f32 reference graphs (weights/reference/*_f32.onnx): the peer of
`stylenet bench` for the style network. Prints one line per figure, median (and best) of --runs
after one warm-up run, on --threads intra-op threads (2: lavapipe uses both cores).

  target/venv-weights/bin/python tools/ort_bench.py [--sizes 384 1024] [--threads 2]

Inputs are a smooth synthetic image (the cost does not depend on content) and a 0.1 style code.
"""
import argparse
import os
import time

import numpy as np
import onnxruntime as ort


def session(model, threads):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def image(size):
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    z = ((np.arange(size)[None, :] * 7 + np.arange(size)[:, None] * 13) % 64).astype(np.float32) / 64
    return np.stack([x, y, z], -1)[None].astype(np.float32)


def median_ms(fn, runs):
    fn()
    t = []
    for _ in range(runs):
        s = time.perf_counter()
        fn()
        t.append((time.perf_counter() - s) * 1e3)
    return float(np.median(t)), float(np.min(t))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=os.environ.get("STYLENET_WEIGHTS", "weights"))
    ap.add_argument("--sizes", type=int, nargs="+", default=[384, 1024])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=10)
    args = ap.parse_args()
    ref = os.path.join(args.weights, "reference")
    p = session(os.path.join(ref, "style_predict_f32.onnx"), args.threads)
    t = session(os.path.join(ref, "style_transform_f32.onnx"), args.threads)
    v = ort.__version__
    med, best = median_ms(lambda: p.run(None, {"style_image": image(256)}), args.runs)
    print(f"onnxruntime {v} f32 {args.threads} threads: predictor 256^2 forward ms: {med:.2f} (best {best:.2f})")
    code = np.full((1, 1, 1, 100), 0.1, np.float32)
    for size in args.sizes:
        x = image(size)
        runs = args.runs if size <= 512 else max(3, args.runs // 3)
        med, best = median_ms(lambda: t.run(None, {"content_image": x, "mobilenet_conv/Conv/BiasAdd": code}), runs)
        print(f"onnxruntime {v} f32 {args.threads} threads: transformer {size}^2 forward ms: {med:.2f} (best {best:.2f})")


if __name__ == "__main__":
    main()
