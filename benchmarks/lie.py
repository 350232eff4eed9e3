"""Speed of the batched Lie-group operations against scipy's Rotation on the same data.

Run: python benchmarks/lie.py [--n 100000] [--repeat 7]
Prints a Markdown table of best-of-repeat times and ratios measured in the same run.
"""

import argparse
import timeit

import numpy as np
from scipy.spatial.transform import Rotation

from vkfpos_filter.lie import se3


def best_time(f, repeat):
    return min(timeit.repeat(f, number=1, repeat=repeat))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    tau = rng.normal(size=(args.n, 6))
    T = se3.exp(tau)
    rotvec, matrices = tau[:, 3:].copy(), T[:, :3, :3].copy()

    scipy_exp = best_time(lambda: Rotation.from_rotvec(rotvec).as_matrix(), args.repeat)
    scipy_log = best_time(lambda: Rotation.from_matrix(matrices).as_rotvec(), args.repeat)
    rows = [
        ("se3.exp", best_time(lambda: se3.exp(tau), args.repeat), scipy_exp, "Rotation.from_rotvec().as_matrix()"),
        ("se3.log", best_time(lambda: se3.log(T), args.repeat), scipy_log, "Rotation.from_matrix().as_rotvec()"),
        (
            "se3.adjoint",
            best_time(lambda: se3.adjoint(T), args.repeat),
            scipy_exp,
            "Rotation.from_rotvec().as_matrix()",
        ),
        (
            "se3.right_jacobian",
            best_time(lambda: se3.right_jacobian(tau), args.repeat),
            scipy_exp,
            "Rotation.from_rotvec().as_matrix()",
        ),
    ]
    print(f"n = {args.n}, best of {args.repeat}")
    print("| operation | time (ms) | reference | reference time (ms) | ratio |")
    print("|---|---|---|---|---|")
    for name, ours, ref, ref_name in rows:
        print(f"| {name} | {1e3 * ours:.1f} | {ref_name} | {1e3 * ref:.1f} | {ours / ref:.2f}x |")


if __name__ == "__main__":
    main()
