"""Batch encoding of one sequence by stprim and by alphacsc, CPU time side by side.

By hand, never in CI (it needs alphacsc 0.4.1 from the Python package index):

    scripts/compare_alphacsc.sh            # the reference instance, seed 1
    SEED=3 scripts/compare_alphacsc.sh

stprim solves SPEC §2 (box and coverage constraints, δ = 1.3) to a certified
relative gap of 1e-6 and of 1e-8 (its default); alphacsc's `update_z_multi` solves its own problem (an
l1 penalty, reg = 0.01 λ_max, no box or coverage) by LGCD to tol 1e-6, on the
same frames with the same dictionary. The two problems differ: this compares
the cost of coding a sequence, not the answers.
"""
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
from alphacsc.update_z_multi import update_z_multi
from alphacsc.utils.dictionary import get_lambda_max


def children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main():
    directory, stprim = sys.argv[1], sys.argv[2]
    prims = json.load(open(os.path.join(directory, "dict.json")))["primitives"]
    # alphacsc's atoms are (channels, times); stprim's weights frame-major.
    q = max(len(p["weights"]) for p in prims)
    channels = len(prims[0]["weights"][0])
    D = np.zeros((len(prims), channels, q))
    for k, p in enumerate(prims):
        w = np.array(p["weights"])
        D[k, :, : len(w)] = w.T
    Y = np.loadtxt(os.path.join(directory, "frames.csv"), delimiter=",", skiprows=1)
    X = Y.T[None, :, :].copy()
    reg = 0.01 * get_lambda_max(X, D).max()
    # The first call compiles alphacsc's numba kernels: not timed.
    update_z_multi(X, D, reg, solver="lgcd", solver_kwargs=dict(tol=1e-6))
    start = time.process_time()
    z = update_z_multi(X, D, reg, solver="lgcd", solver_kwargs=dict(tol=1e-6))[0]
    alphacsc = time.process_time() - start
    print(f"frames {Y.shape[0]}, channels {channels}, primitives {len(prims)} of {q} frames")
    print(f"alphacsc update_z_multi (LGCD, tol 1e-6, reg 0.01 λ_max): {alphacsc:.3f} CPU-s, "
          f"{int((z != 0).sum())} nonzero")
    # The target is a certified relative gap of 1e-6; 1e-8 is
    # `stprim encode`'s default.
    for tolerance in ["1e-6", "1e-8"]:
        before = children_cpu()
        out = subprocess.run(
            [stprim, "encode", "--dict", os.path.join(directory, "dict.json"),
             "--input", os.path.join(directory, "frames.csv"), "--tolerance", tolerance,
             "--json"],
            check=True, capture_output=True, text=True,
        ).stdout
        ours = children_cpu() - before
        summary = json.loads(out)
        print(f"stprim encode --tolerance {tolerance} (certified gap {summary['gap']:.1e}, "
              f"{summary['iterations']} iterations): {ours:.3f} CPU-s (the whole command), "
              f"{summary['active']} nonzero; stprim / alphacsc: {ours / alphacsc:.2f}")

if __name__ == "__main__":
    main()
