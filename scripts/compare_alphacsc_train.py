"""Training by stprim and by alphacsc on the same recordings, CPU time and test error side by side.

By hand, never in CI (it needs alphacsc 0.4.1 from the Python package index):

    scripts/compare_alphacsc_train.sh            # seeds 1, 2, 3
    SEEDS="7 8" scripts/compare_alphacsc_train.sh

The recordings come from a generator written here, not stprim's (issue 16's
setting): 2 primitives of 40 frames in D = 4 channels, each Gaussian-filtered
white noise under a sin² taper, amplitude 20; occurrences 5-40 frames apart,
never overlapping, at strengths 0.5-1; noise of standard deviation 1; 2 000
frames to train on and 2 000 more of the same primitives to test on.

Both are given the true count and length (2 primitives of 40 frames).
stprim: `stprim train --format csv --primitives 2 --length 40` (its defaults
otherwise), then `stprim encode` of the test recording with the dictionary.
alphacsc: `BatchCDL(n_atoms=2, n_times_atom=40, rank1=False, n_iter=100,
solver_z="lgcd")` (its default reg = 0.1 of λ_max), then `transform` of the
test recording. Test error: the RMS of the test recording's residual.
alphacsc's first fit compiles its numba kernels and is not timed.
"""
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
from alphacsc import BatchCDL
from alphacsc.utils.convolution import construct_X_multi

CHANNELS, LENGTH, PRIMITIVES, FRAMES = 4, 40, 2, 2000


def children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def primitives(rng):
    sigma = LENGTH / 6
    margin = int(3 * sigma) + 1
    kernel = np.exp(-0.5 * (np.arange(-margin, margin + 1) / sigma) ** 2)
    taper = np.sin(np.pi * np.arange(LENGTH) / (LENGTH - 1)) ** 2
    out = []
    for _ in range(PRIMITIVES):
        raw = rng.standard_normal((LENGTH + 2 * margin, CHANNELS))
        smooth = np.stack([np.convolve(raw[:, c], kernel, mode="valid") for c in range(CHANNELS)], 1)
        w = smooth[:LENGTH] * taper[:, None]
        out.append(20 * w / np.abs(w).max())
    return out


def recording(rng, prims):
    y = np.zeros((FRAMES, CHANNELS))
    t = int(rng.integers(5, 40))
    while t + LENGTH <= FRAMES:
        p = int(rng.integers(PRIMITIVES))
        y[t:t + LENGTH] += rng.uniform(0.5, 1.0) * prims[p]
        t += LENGTH + int(rng.integers(5, 41))
    return y + rng.standard_normal(y.shape)


def write_csv(path, y):
    header = ",".join(f"c{c}" for c in range(CHANNELS))
    np.savetxt(path, y, delimiter=",", header=header, comments="")


def stprim_run(stprim, directory, train, test):
    before = children_cpu()
    report = json.loads(subprocess.run(
        [stprim, "train", "--format", "csv", "--input", train, "--primitives", str(PRIMITIVES),
         "--length", str(LENGTH), "--json", "--out", os.path.join(directory, "dict.json")],
        check=True, capture_output=True, text=True,
    ).stdout)
    seconds = children_cpu() - before
    out = subprocess.run(
        [stprim, "encode", "--dict", os.path.join(directory, "dict.json"), "--input", test,
         "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    objective = json.loads(out)["objective"]
    return seconds, np.sqrt(2 * objective / (FRAMES * CHANNELS)), report


def alphacsc_run(train, test, seed):
    X = train.T[None].copy()
    cdl = BatchCDL(n_atoms=PRIMITIVES, n_times_atom=LENGTH, rank1=False, n_iter=100,
                   solver_z="lgcd", verbose=0, random_state=seed)
    start = time.process_time()
    cdl.fit(X)
    seconds = time.process_time() - start
    z = cdl.transform(test.T[None].copy())
    residual = test.T[None] - construct_X_multi(z, D=cdl.D_hat_)
    return seconds, np.sqrt(np.mean(residual ** 2))


def main():
    stprim, seeds = sys.argv[1], [int(s) for s in sys.argv[2:]]
    # Compile alphacsc's kernels once, untimed.
    warm = np.random.default_rng(0).standard_normal((1, CHANNELS, 400))
    BatchCDL(n_atoms=1, n_times_atom=10, rank1=False, n_iter=2, verbose=0).fit(warm)
    for seed in seeds:
        rng = np.random.default_rng(seed)
        prims = primitives(rng)
        train, test = recording(rng, prims), recording(rng, prims)
        with tempfile.TemporaryDirectory() as directory:
            paths = [os.path.join(directory, n) for n in ("train.csv", "test.csv")]
            write_csv(paths[0], train)
            write_csv(paths[1], test)
            ours, ours_error, report = stprim_run(stprim, directory, *paths)
        theirs, theirs_error = alphacsc_run(train, test, seed)
        print(f"seed {seed}: stprim train {ours:.2f} CPU-s ({report['stop']} after "
              f"{report['alternations']} alternations, lengths {report['lengths']}), "
              f"test RMS error {ours_error:.3f}; "
              f"alphacsc BatchCDL {theirs:.2f} CPU-s, test RMS error {theirs_error:.3f}; "
              f"stprim / alphacsc time {ours / theirs:.2f}")


if __name__ == "__main__":
    main()
