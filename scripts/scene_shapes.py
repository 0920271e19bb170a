#!/usr/bin/env python3
"""Prints the shape statistics of `bvhq scenes info` for scenes as a Markdown table.

    python3 scripts/scene_shapes.py BVHQ SCENE...

SCENE is a scene file, a folder of scene files (.ply/.obj/.gltf/.glb) or a zoo spec
(`zoo:KIND[:BUDGET[:SEED]]`; `zoo:all` for every kind at its default budget). The columns are
described in bvhq_scenes::shape and docs/results.md.
"""
import json
import os
import subprocess
import sys


def scenes(items, bvhq):
    for it in items:
        if it == "zoo:all":
            out = subprocess.run([bvhq, "scenes", "list"], check=True, capture_output=True, text=True).stdout
            for line in out.splitlines()[1:]:
                yield "zoo:" + line.split()[0]
        elif os.path.isdir(it):
            for f in sorted(os.listdir(it)):
                if f.rsplit(".", 1)[-1].lower() in ("ply", "obj", "gltf", "glb"):
                    yield os.path.join(it, f)
        else:
            yield it


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    bvhq = sys.argv[1]
    print("| scene | triangles | area CV | area spread (log10 p99/p1) | axis-facing area | median aspect "
          "| median box SA / area | extent / median edge |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for s in scenes(sys.argv[2:], bvhq):
        r = subprocess.run([bvhq, "scenes", "info", s, "--json"], capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"{s}: bvhq scenes info failed: {r.stderr.strip()}")
        d = json.loads(r.stdout)
        sh = d["shape"]
        print(f"| {d['name']} | {d['triangles']:,} | {sh['area_cv']:.2f} | {sh['area_log_spread']:.2f} "
              f"| {sh['axis_facing_area']:.2f} | {sh['median_aspect']:.2f} | {sh['median_box_over_area']:.2f} "
              f"| {sh['extent_over_edge']:.0f} |")


if __name__ == "__main__":
    main()
