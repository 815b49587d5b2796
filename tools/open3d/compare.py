#!/usr/bin/env python3
"""Times Open3D's plane + clustering baseline against the station pipeline on the
same 640x480 PLY frame, side by side in one run.

Open3D: segment_plane(0.01, 3, 1000) on the whole cloud, then cluster_dbscan(0.02, 10)
on the off-plane points. Station: the full perception pipeline (plane, floor,
clusters, line and cylinder fits, grasp frames), timed by its release bench binary.

Usage (from the repository root, with open3d installed in a virtualenv):
    python tools/open3d/compare.py [--cloud FRAME.ply] [--runs N]

Without --cloud the station bench renders its simulator frame and saves it so both
sides read exactly the same file.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time


def station_median(cloud, runs):
    cmd = ["cargo", "bench", "-q", "-p", "station", "--bench", "speed", "--",
           "--cloud", cloud, "--runs", str(runs)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    sys.stdout.write(out)
    match = re.search(r"median_ms=([0-9.]+)", out)
    if not match:
        sys.exit("station bench printed no median")
    return float(match.group(1))


def render_frame(path):
    cmd = ["cargo", "bench", "-q", "-p", "station", "--bench", "speed", "--",
           "--write-ply", path, "--runs", "1"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def open3d_median(cloud, runs):
    import numpy as np
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(cloud, remove_nan_points=True)
    print(f"open3d {o3d.__version__}: {len(pcd.points)} finite points")
    o3d.utility.random.seed(1)
    times, planes, clusters = [], [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        _, inliers = pcd.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=1000)
        rest = pcd.select_by_index(inliers, invert=True)
        labels = np.asarray(rest.cluster_dbscan(eps=0.02, min_points=10))
        times.append((time.perf_counter() - t0) * 1e3)
        planes.append(len(inliers))
        clusters.append(int(labels.max()) + 1 if labels.size else 0)
    median = statistics.median(times)
    print(f"open3d segment_plane + cluster_dbscan: plane {planes[-1]} inliers, "
          f"{clusters[-1]} clusters, median {median:.2f} ms over {runs} runs")
    return median


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cloud", help="PLY frame (default: the station bench's simulator frame)")
    parser.add_argument("--runs", type=int, default=10, help="timed Open3D runs (station runs 5x as many)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        cloud = args.cloud
        if cloud is None:
            cloud = os.path.join(tmp, "frame.ply")
            render_frame(cloud)
        ours = station_median(cloud, args.runs * 5)
        theirs = open3d_median(cloud, args.runs)
    print()
    print(f"{'pipeline':<44}{'median ms':>10}")
    print(f"{'station (full Method B pipeline)':<44}{ours:>10.2f}")
    print(f"{'open3d (segment_plane + cluster_dbscan)':<44}{theirs:>10.2f}")
    print(f"ratio open3d / station: {theirs / ours:.1f}x")


if __name__ == "__main__":
    main()
