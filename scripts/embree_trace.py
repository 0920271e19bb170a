#!/usr/bin/env python3
"""Trace a bvhq ray file with Embree and compare it with bvhq's scalar kernel.

Embree is called through the `embreex` package (pip install embreex numpy). Its
`EmbreeScene.run()` is a Cython loop that calls Embree's single-ray API once per ray:
`rtcIntersect1` for closest-hit rays (primary, diffuse) and `rtcOccluded1` for any-hit rays
(shadow, ao). No packet or stream call is used. The time per ray reported here is one `run()`
call over the whole ray file divided by the number of rays, so it includes embreex's per-ray
loop (reading the numpy arrays, filling the RTCRayHit, storing t and the primitive id) and the
per-call allocation of the output arrays, amortised over all rays. The "floor" line measures the
same loop on rays that miss the scene's bounds, an upper bound on that overhead.

The BVH is Embree's default for a static scene: no scene flags (robust off unless --robust;
embreex itself turns RTC_SCENE_FLAG_ROBUST on by default), build quality MEDIUM (embreex never
calls rtcSetSceneBuildQuality), one triangle geometry.

Single thread: embreex creates its device with rtcNewDevice(NULL) and this Embree build reads
no config file, so `threads=1` cannot be passed. Instead the process pins itself to the CPU it
runs on before numpy or Embree start any thread: TBB then sees one CPU and starts no workers
(the BVH build runs on the calling thread too). The ray queries always run on the calling
thread. --no-pin keeps the default (parallel build, unpinned trace).

Inputs (docs/formats.md): the scene as binary little-endian PLY, a `.rays` file from
`bvhq rays`, optionally a `.hits` file from `bvhq trace --hits` to compare hit/miss and t
ray by ray. The scene hash in the ray file is checked (needs the `blake3` package; without it
only the scene name is compared, with a warning).

Example:
  bvhq rays SCENE.ply --kind diffuse --out d.rays
  bvhq trace TREE.bvhq --rays d.rays --kernel scalar --hits d.hits --json d.json
  python3 scripts/embree_trace.py SCENE.ply d.rays --hits d.hits --bvhq-json d.json --json out.jsonl
"""

import os
import sys

SCRIPT_VERSION = 1
MISS = 0xFFFF_FFFF


def _current_cpu():
    """The CPU this process runs on now (field 39 of /proc/self/stat), or None."""
    try:
        with open("/proc/self/stat") as f:
            stat = f.read()
        return int(stat[stat.rindex(")") + 2 :].split()[36])
    except (OSError, ValueError, IndexError):
        return None


def _pin_before_threads(argv):
    """Pin the process to its current CPU before numpy / TBB create threads (see the module doc)."""
    if "--no-pin" in argv or not hasattr(os, "sched_setaffinity"):
        return None
    cpu = _current_cpu()
    allowed = os.sched_getaffinity(0)
    if cpu is None or cpu not in allowed:
        cpu = min(allowed)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        return None
    return cpu


PINNED_CPU = _pin_before_threads(sys.argv) if __name__ == "__main__" else None

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import struct  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

try:
    import blake3  # noqa: E402
except ImportError:  # the hash checks are skipped with a warning
    blake3 = None


class InputError(Exception):
    """Bad input: names the file and the place, as bvhq's own errors do (exit code 2)."""

    def __init__(self, file, place, message):
        super().__init__(f"{file}: {place}: {message}" if place else f"{file}: {message}")


# --------------------------------------------------------------------------------------------
# PLY (binary little-endian; the format the shared scenes and `bvhq` itself write)

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _ply_header(data, path):
    if not data.startswith(b"ply"):
        raise InputError(path, "byte 0", "not a PLY file (no 'ply' magic)")
    end = data.find(b"end_header")
    if end < 0:
        raise InputError(path, "header", "no end_header line")
    body = end + len(b"end_header")
    if data[body : body + 2] == b"\r\n":
        body += 2
    elif data[body : body + 1] == b"\n":
        body += 1
    else:
        raise InputError(path, "header", "end_header is not followed by a newline")
    elements, fmt = [], None
    for no, raw in enumerate(data[:end].decode("ascii", "replace").splitlines()[1:], start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        where = f"line {no}"
        if words[0] == "format":
            fmt = words[1:]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append({"name": words[1], "count": int(words[2]), "props": []})
        elif words[0] == "property" and elements:
            if len(words) == 5 and words[1] == "list" and words[2] in PLY_TYPES and words[3] in PLY_TYPES:
                elements[-1]["props"].append(("list", words[4], words[2], words[3]))
            elif len(words) == 3 and words[1] in PLY_TYPES:
                elements[-1]["props"].append(("scalar", words[2], words[1]))
            else:
                raise InputError(path, where, f"cannot read property line '{raw.strip()}'")
        else:
            raise InputError(path, where, f"unexpected header line '{raw.strip()}'")
    if fmt != ["binary_little_endian", "1.0"]:
        raise InputError(
            path, "header", f"format {' '.join(fmt or ['missing'])}: this script reads binary_little_endian 1.0 only"
        )
    return elements, body


def _read_list_element(data, offset, element, wanted, path):
    """Walks an element with list properties row by row; returns (new offset, rows of `wanted`)."""
    rows = []
    for r in range(element["count"]):
        for prop in element["props"]:
            if prop[0] == "scalar":
                offset += np.dtype(PLY_TYPES[prop[2]]).itemsize
                continue
            ct, it = np.dtype("<" + PLY_TYPES[prop[2]]), np.dtype("<" + PLY_TYPES[prop[3]])
            if offset + ct.itemsize > len(data):
                raise InputError(path, f"byte {offset}", f"file ends inside {element['name']} {r}")
            n = int(np.frombuffer(data, ct, 1, offset)[0])
            offset += ct.itemsize
            if n < 0 or offset + n * it.itemsize > len(data):
                raise InputError(path, f"byte {offset}", f"{element['name']} {r}: list of {n} runs past the end")
            if prop[1] == wanted:
                rows.append(np.frombuffer(data, it, n, offset).astype(np.int64))
            offset += n * it.itemsize
    return offset, rows


def read_ply(path):
    """Positions (n×3 float32) and triangles (m×3 uint32), polygons fan-triangulated like bvhq."""
    with open(path, "rb") as f:
        data = f.read()
    elements, offset = _ply_header(data, path)
    positions, triangles = None, None
    for el in elements:
        scalars = all(p[0] == "scalar" for p in el["props"])
        if scalars:
            dtype = np.dtype([(p[1], "<" + PLY_TYPES[p[2]]) for p in el["props"]])
            size = el["count"] * dtype.itemsize
            if offset + size > len(data):
                raise InputError(path, f"byte {offset}", f"element {el['name']}: {el['count']} rows run past the end")
            rows = np.frombuffer(data, dtype, el["count"], offset)
            offset += size
            if el["name"] == "vertex":
                if not all(c in dtype.names for c in "xyz"):
                    raise InputError(path, "header", "element vertex has no x, y, z properties")
                positions = np.stack([rows[c].astype(np.float32) for c in "xyz"], axis=1)
            continue
        names = [p[1] for p in el["props"] if p[0] == "list"]
        wanted = next((n for n in ("vertex_indices", "vertex_index") if n in names), None)
        fast = el["name"] == "face" and len(el["props"]) == 1 and wanted is not None
        if fast:  # one list per face, try "every face a triangle" with one vectorised read
            _, _, ct, it = el["props"][0]
            dtype = np.dtype([("n", "<" + PLY_TYPES[ct]), ("i", "<" + PLY_TYPES[it], (3,))])
            size = el["count"] * dtype.itemsize
            if offset + size <= len(data):
                rows = np.frombuffer(data, dtype, el["count"], offset)
                if np.all(rows["n"] == 3):
                    triangles = rows["i"].astype(np.int64)
                    offset += size
                    continue
        offset, lists = _read_list_element(data, offset, el, wanted, path)
        if el["name"] == "face" and wanted is not None:
            tris = [(f[0], f[k], f[k + 1]) for f in lists if len(f) >= 3 for k in range(1, len(f) - 1)]
            triangles = np.array(tris, dtype=np.int64).reshape(-1, 3)
    if offset != len(data):
        raise InputError(path, f"byte {offset}", f"{len(data) - offset} bytes after the last element (wrong counts?)")
    if positions is None or triangles is None or len(triangles) == 0:
        raise InputError(path, "header", "needs an element vertex (x, y, z) and a non-empty element face")
    if not np.all(np.isfinite(positions)):
        raise InputError(path, "vertex", "non-finite vertex position")
    bad = np.flatnonzero((triangles < 0).any(axis=1) | (triangles >= len(positions)).any(axis=1))
    if len(bad):
        raise InputError(path, f"triangle {bad[0]}", f"vertex index out of range (0..{len(positions)})")
    return positions, triangles.astype(np.uint32)


def scene_hash(positions, triangles):
    """bvhq's scene hash (docs/formats.md): blake3 of the length-prefixed f32 positions and u32
    indices, first 16 bytes as hex. None without the blake3 package."""
    if blake3 is None:
        return None
    h = blake3.blake3()
    pos = np.ascontiguousarray(positions, dtype="<f4")
    idx = np.ascontiguousarray(triangles, dtype="<u4")
    h.update(struct.pack("<Q", pos.nbytes))
    h.update(pos.tobytes())
    h.update(struct.pack("<Q", idx.nbytes))
    h.update(idx.tobytes())
    return h.digest()[:16].hex()


# --------------------------------------------------------------------------------------------
# .rays and .hits files (docs/formats.md)

RAY_DTYPE = np.dtype([("org", "<f4", (3,)), ("dir", "<f4", (3,)), ("t_min", "<f4"), ("t_max", "<f4")])
HIT_DTYPE = np.dtype([("t", "<f4"), ("tri", "<u4")])


def _read_framed(path, magic, record, what):
    """magic, version 1, JSON header, N records (N = header['rays']), 16-byte blake3 check."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 32 or data[:8] != magic:
        raise InputError(path, "byte 0", f"not a bvhq {what} file (bad magic or too short)")
    version, hlen = struct.unpack_from("<II", data, 8)
    if version != 1:
        raise InputError(path, "byte 8", f"{what} file version {version}, this script reads version 1")
    if len(data) < 16 + hlen + 16:
        raise InputError(path, "byte 16", "file ends inside the JSON header: truncated")
    try:
        header = json.loads(data[16 : 16 + hlen])
    except ValueError as e:
        raise InputError(path, "byte 16", f"bad JSON header: {e}") from None
    n = header.get("rays")
    body = 16 + hlen
    if not isinstance(n, int) or len(data) - body != n * record.itemsize + 16:
        raise InputError(
            path,
            f"byte {body}",
            f"header promises {n} records but {len(data) - body} bytes follow: truncated or corrupt",
        )
    checked = False
    if blake3 is not None:
        if blake3.blake3(data[:-16]).digest()[:16] != data[-16:]:
            raise InputError(path, f"byte {len(data) - 16}", "checksum mismatch: the file is corrupt")
        checked = True
    return header, np.frombuffer(data, record, n, body), checked, body


def read_rays(path):
    header, rays, checked, body = _read_framed(path, b"BVHQRAYS", RAY_DTYPE, "ray")
    if header.get("format") != "bvhq-rays":
        raise InputError(path, "byte 16", f"header format '{header.get('format')}' is not bvhq-rays")
    if header.get("query") not in ("closest", "any"):
        raise InputError(path, "byte 16", f"header query '{header.get('query')}' is neither closest nor any")
    org, d, t0, t1 = rays["org"], rays["dir"], rays["t_min"], rays["t_max"]
    problems = [
        (~np.isfinite(org).all(axis=1), "origin is not finite"),
        (~np.isfinite(d).all(axis=1), "direction is not finite"),
        ((d == 0).all(axis=1), "direction has zero length"),
        (~np.isfinite(t0) | (t0 < 0), "t_min must be finite and >= 0"),
        (np.isnan(t1) | (t1 < t0), "t_max must be >= t_min"),
        # embreex sets tnear = 0 for every ray; bvhq generates t_min = 0 for every kind.
        (t0 != 0, "t_min is not 0, but embreex always traces from tnear = 0"),
    ]
    for bad, message in problems:
        idx = np.flatnonzero(bad)
        if len(idx):
            raise InputError(path, f"ray {idx[0]} (byte {body + idx[0] * RAY_DTYPE.itemsize})", message)
    if len(rays) == 0:
        raise InputError(path, "", "the ray file holds no rays")
    return header, rays, checked


def read_hits(path):
    header, hits, checked, _ = _read_framed(path, b"BVHQHITS", HIT_DTYPE, "hits")
    if header.get("format") != "bvhq-hits":
        raise InputError(path, "byte 16", f"header format '{header.get('format')}' is not bvhq-hits")
    return header, hits, checked


# --------------------------------------------------------------------------------------------
# Embree


def embree_scene(positions, triangles, robust):
    """A committed Embree scene (one triangle geometry, default build quality) and the
    seconds spent copying the mesh in and building the BVH."""
    from embreex import mesh_construction, rtcore, rtcore_scene

    device = rtcore.EmbreeDevice()
    scene = rtcore_scene.EmbreeScene(device, robust=robust)
    t0 = time.perf_counter()
    mesh = mesh_construction.TriangleMesh(scene, positions, triangles.astype(np.int32))
    t1 = time.perf_counter()
    # embreex commits (builds the BVH) on the first query: one ray does it.
    one = np.zeros((1, 3), np.float32)
    scene.run(one, one + 1, query="OCCLUDED")
    t2 = time.perf_counter()
    version = repr(device).split(":", 1)[-1].strip()
    return {"scene": scene, "mesh": mesh, "device": device, "version": version, "copy_s": t1 - t0, "build_s": t2 - t1}


def embree_build_info():
    """Embree's own description of its build and this CPU (`rtcNewDevice("verbose=1")` through
    ctypes on the library embreex ships, stdout captured): a dict of the lines we report, or
    None where that library cannot be found or called."""
    import ctypes
    import glob
    import tempfile

    import embreex

    libs = glob.glob(os.path.join(os.path.dirname(embreex.__file__), "..", "embreex.libs", "libembree4*"))
    if not libs:
        return None
    try:
        lib = ctypes.CDLL(libs[0])
        lib.rtcNewDevice.restype = ctypes.c_void_p
        lib.rtcNewDevice.argtypes = [ctypes.c_char_p]
        lib.rtcReleaseDevice.argtypes = [ctypes.c_void_p]
        sys.stdout.flush()
        saved = os.dup(1)
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 1)
            try:
                lib.rtcReleaseDevice(lib.rtcNewDevice(b"verbose=1"))
                ctypes.CDLL(None).fflush(None)
            finally:
                os.dup2(saved, 1)
                os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace")
    except (OSError, AttributeError):
        return None
    info, section = {}, ""
    for line in text.splitlines():
        key, sep, value = line.strip().partition(":")
        if line.strip().endswith("(compile time enabled)"):
            info["compiled_targets"] = line.strip()[: -len("(compile time enabled)")].strip()
        elif line.strip() == "Config":
            section = "config_"
        elif sep and key.strip() in ("Build", "Targets", "Tasking", "Features") and value.strip():
            info[section + key.strip().lower()] = " ".join(value.split())
        elif line.strip().startswith("Embree Ray Tracing Kernels"):
            info["version"] = line.strip()[len("Embree Ray Tracing Kernels") :].strip()
    info["ftz_daz_off_warning"] = "Flush to Zero" in text
    return info


def embree_trace(scene, org, dirs, t_max, query, cpu_ns=None):
    """One run() over all rays: (wall ns, t per ray, primitive id per ray or -1); the thread's
    CPU time of the run is appended to `cpu_ns` if given. For any-hit rays embreex reports only
    occluded or not: t is NaN and the id is 0 for a hit."""
    tfar = t_max.copy()  # run() writes into it
    cpu0, start = time.thread_time_ns(), time.perf_counter_ns()
    if query == "closest":
        out = scene.run(org, dirs, dists=tfar, query="INTERSECT", output=1)
        t, ids = out["tfar"], out["primID"]
    else:
        ids = scene.run(org, dirs, dists=tfar, query="OCCLUDED")
        t = np.full(len(ids), np.nan, np.float32)
    ns = time.perf_counter_ns() - start
    if cpu_ns is not None:
        cpu_ns.append(time.thread_time_ns() - cpu0)
    return ns, t, ids


def time_runs(fns, warmup, reps):
    """Warm-up runs, then `reps` rounds that run every function of `fns` once in turn (so a
    change of machine load hits them alike), garbage collector off. Each function returns the
    ns/ray of its run; returns the samples per function."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    samples = [[] for _ in fns]
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(reps):
            for fn, out in zip(fns, samples):
                out.append(fn())
    finally:
        if gc_was:
            gc.enable()
    return samples


def summary(samples):
    s = np.array(samples)
    med = float(np.median(s))
    return {
        "median_ns_per_ray": med,
        "min_ns_per_ray": float(s.min()),
        "max_ns_per_ray": float(s.max()),
        "mrays_per_s": 1e3 / med if med > 0 else 0.0,
        "samples_ns_per_ray": [float(x) for x in s],
    }


def floor_rays(org, dirs, positions):
    """The same directions from points outside the scene's bounds, pointing away from it: every
    ray misses the root box, so the time is embreex's loop plus the call (the overhead floor)."""
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    centre, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) or 1.0
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    return np.ascontiguousarray(centre + unit * (2.0 * diag), np.float32), np.ascontiguousarray(unit, np.float32)


def compare_hits(query, bvhq_hits, e_t, e_id, rel_tol):
    """Ray-by-ray agreement with bvhq's .hits (its scalar kernel)."""
    b_hit = bvhq_hits["tri"] != MISS
    e_hit = e_id >= 0
    n = len(b_hit)
    same = b_hit == e_hit
    out = {
        "rays": n,
        "bvhq_hits": int(b_hit.sum()),
        "embree_hits": int(e_hit.sum()),
        "hit_miss_agree": float(same.mean()),
        "bvhq_hit_embree_miss": int((b_hit & ~e_hit).sum()),
        "bvhq_miss_embree_hit": int((~b_hit & e_hit).sum()),
    }
    disagree = ~same
    if query == "closest":
        both = b_hit & e_hit
        b_t = np.where(both, bvhq_hits["t"], 1.0).astype(np.float64)  # misses: t = t_max, maybe inf
        t_ok = both & (np.abs(np.where(both, e_t, 1.0) - b_t) <= rel_tol * np.abs(b_t))
        agree = same & (~both | t_ok)
        out.update(
            {
                "t_rel_tol": rel_tol,
                "both_hit": int(both.sum()),
                "t_agree_of_both_hit": float(t_ok[both].mean()) if both.any() else 1.0,
                "triangle_agree_of_both_hit": (
                    float((e_id[both] == bvhq_hits["tri"][both]).mean()) if both.any() else 1.0
                ),
                "agree": float(agree.mean()),
            }
        )
        disagree = ~agree
    first = np.flatnonzero(disagree)[:5]
    out["first_disagreements"] = [
        {
            "ray": int(i),
            "bvhq_t": float(bvhq_hits["t"][i]),
            "bvhq_tri": int(bvhq_hits["tri"][i]) if bvhq_hits["tri"][i] != MISS else -1,
            "embree_t": float(e_t[i]),
            "embree_tri": int(e_id[i]),
        }
        for i in first
    ]
    return out


# --------------------------------------------------------------------------------------------


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def bvhq_scalar_ns(path, n_rays):
    """The scalar median ns/ray from `bvhq trace --json` output."""
    try:
        with open(path) as f:
            report = json.load(f)
    except (OSError, ValueError) as e:
        raise InputError(path, "", f"cannot read bvhq trace JSON: {e}") from None
    if report.get("rays") != n_rays:
        raise InputError(path, "rays", f"{report.get('rays')} rays, the ray file has {n_rays}: another ray file?")
    for t in report.get("timings", []):
        if t.get("kernel") == "scalar":
            return float(t["median_ns_per_ray"])
    raise InputError(path, "timings", "no scalar kernel timing (run bvhq trace with --kernel scalar or both)")


def bvhq_run(binary, tree, rays, scene, n_rays):
    """One `bvhq trace --kernel scalar --reps 1 --warmup 1` run of the same rays: its ns/ray.
    It inherits this process's CPU pinning, so both tracers run on the same CPU."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "trace.json")
        cmd = [binary, "trace", tree, "--rays", rays, "--scene", scene, "--kernel", "scalar"]
        cmd += ["--reps", "1", "--warmup", "1", "--json", out]
        done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if done.returncode != 0:
            raise InputError(tree, "", f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
        return bvhq_scalar_ns(out, n_rays)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="the scene, binary little-endian PLY")
    ap.add_argument("rays", help="a .rays file from `bvhq rays` for this scene")
    ap.add_argument("--hits", help="a .hits file from `bvhq trace --hits` for the same rays, to compare")
    ap.add_argument("--warmup", type=int, default=2, help="untimed runs first (default 2)")
    ap.add_argument("--reps", type=int, default=7, help="timed runs (default 7)")
    ap.add_argument("--t-rel-tol", type=float, default=1e-4, help="relative t tolerance (default 1e-4)")
    ap.add_argument("--robust", action="store_true", help="set RTC_SCENE_FLAG_ROBUST (off = Embree's default)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    ap.add_argument("--no-floor", action="store_true", help="skip the overhead-floor measurement")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--bvhq-ns", type=float, help="bvhq's scalar ns/ray on the same rays, for the ratio")
    g.add_argument("--bvhq-json", help="`bvhq trace --json` output: its scalar median ns/ray gives the ratio")
    g.add_argument(
        "--bvhq",
        metavar="BIN",
        help="run `BIN trace TREE --kernel scalar --reps 1` once per round, between the Embree runs (needs --tree)",
    )
    ap.add_argument("--tree", help="the .bvhq tree for --bvhq")
    ap.add_argument("--json", help="append one JSON line with every parameter and number to this file")
    a = ap.parse_args(argv)
    if not (0 <= a.warmup <= 100 and 1 <= a.reps <= 1000):
        ap.error("--warmup must be in 0..=100 and --reps in 1..=1000")
    if not (0 < a.t_rel_tol < 1):
        ap.error("--t-rel-tol must be in (0, 1)")
    if bool(a.bvhq) != bool(a.tree):
        ap.error("--bvhq and --tree go together")
    if a.bvhq_ns is not None and not a.bvhq_ns > 0:
        ap.error("--bvhq-ns must be > 0")
    try:
        import embreex  # noqa: F401
    except ImportError:
        print("embree_trace: the embreex package is missing: pip install embreex numpy", file=sys.stderr)
        return 1
    if blake3 is None:
        print("warning: no blake3 package (pip install blake3): checksums and the scene hash are not checked")

    load_before = os.getloadavg()
    positions, triangles = read_ply(a.scene)
    header, rays, rays_checked = read_rays(a.rays)
    h = scene_hash(positions, triangles)
    if h is not None and h != header.get("scene_hash"):
        raise InputError(
            a.rays,
            "header",
            f"rays are for scene {header.get('scene_name')} ({header.get('scene_hash')}), not {a.scene} ({h})",
        )
    if h is None and header.get("scene_name") != os.path.splitext(os.path.basename(a.scene))[0]:
        print(f"warning: ray file scene '{header.get('scene_name')}' is not named like {a.scene}")
    query, kind, n = header["query"], header.get("kind"), len(rays)
    hits = None
    if a.hits:
        hheader, hits, _ = read_hits(a.hits)
        for key in ("scene_hash", "kind", "query", "rays"):
            want = n if key == "rays" else header.get(key)
            if hheader.get(key) != want:
                raise InputError(a.hits, "header", f"{key} {hheader.get(key)!r} does not match the ray file's {want!r}")
        bad = np.flatnonzero((hits["tri"] != MISS) & (hits["tri"] >= len(triangles)))
        if len(bad):
            i = bad[0]
            raise InputError(a.hits, f"hit {i}", f"triangle id {hits['tri'][i]} >= {len(triangles)} triangles")

    org = np.ascontiguousarray(rays["org"], np.float32)
    dirs = np.ascontiguousarray(rays["dir"], np.float32)
    t_max = np.ascontiguousarray(rays["t_max"], np.float32)
    e = embree_scene(positions, triangles, a.robust)
    scene = e["scene"]
    print(
        f"scene  {a.scene}: {len(triangles)} triangles, hash {h or 'not checked'}; Embree {e['version']} "
        f"(embreex {embreex.__version__}), build {e['build_s'] * 1e3:.1f} ms "
        f"{'(1 thread, pinned to CPU %d)' % PINNED_CPU if PINNED_CPU is not None else '(default threads)'}"
    )
    build_info = embree_build_info()
    if build_info:
        print(
            f"embree {build_info.get('build', '?')} build, ISA targets compiled in: "
            f"{build_info.get('compiled_targets', '?')} (it runs the best this CPU supports)"
        )
    print(f"rays   {a.rays}: {n} {kind} rays ({query} hit), checksum {'ok' if rays_checked else 'not checked'}")

    cpu_ns = []  # the Embree runs' thread CPU time, warm-up runs first
    runs = [lambda: embree_trace(scene, org, dirs, t_max, query, cpu_ns)[0] / n]
    if not a.no_floor:
        f_org, f_dir = floor_rays(org, dirs, positions)
        f_tmax = np.full(n, np.inf, np.float32)
        floor_cpu_ns = []
        runs.append(lambda: embree_trace(scene, f_org, f_dir, f_tmax, query, floor_cpu_ns)[0] / n)
    if a.bvhq:
        runs.append(lambda: bvhq_run(a.bvhq, a.tree, a.rays, a.scene, n))
    samples = time_runs(runs, a.warmup, a.reps)
    timing = summary(samples[0])
    cpu_timing = summary([c / n for c in cpu_ns[a.warmup :]])
    path = "rtcIntersect1" if query == "closest" else "rtcOccluded1"
    print(
        f"embree {path:<14} {timing['median_ns_per_ray']:9.1f} ns/ray  {timing['mrays_per_s']:7.3f} Mrays/s  "
        f"(min {timing['min_ns_per_ray']:.1f}, max {timing['max_ns_per_ray']:.1f}, {a.reps} runs; "
        f"thread CPU time {cpu_timing['median_ns_per_ray']:.1f} ns/ray)"
    )
    floor, floor_cpu_timing, net_ns, net_cpu_ns = None, None, None, None
    if not a.no_floor:
        floor = summary(samples[1])
        floor_cpu_timing = summary([c / n for c in floor_cpu_ns[a.warmup :]])
        net_ns = timing["median_ns_per_ray"] - floor["median_ns_per_ray"]
        net_cpu_ns = cpu_timing["median_ns_per_ray"] - floor_cpu_timing["median_ns_per_ray"]
        print(
            f"floor  rays missing the bounds {floor['median_ns_per_ray']:7.1f} ns/ray (embreex loop + call overhead; "
            f"CPU time {floor_cpu_timing['median_ns_per_ray']:.1f}); trace minus floor {net_ns:.1f} ns/ray "
            f"(CPU time {net_cpu_ns:.1f})"
        )

    agreement = None
    if hits is not None:
        _, e_t, e_id = embree_trace(scene, org, dirs, t_max, query)
        agreement = compare_hits(query, hits, e_t, e_id, a.t_rel_tol)
        line = f"hits   hit/miss agree {100 * agreement['hit_miss_agree']:.3f}%"
        if query == "closest":
            line += (
                f", t within {a.t_rel_tol:g} rel {100 * agreement['t_agree_of_both_hit']:.3f}%"
                f" of {agreement['both_hit']} both-hit rays,"
                f" same triangle {100 * agreement['triangle_agree_of_both_hit']:.3f}%;"
                f" all agree {100 * agreement['agree']:.3f}%"
            )
        only_b, only_e = agreement["bvhq_hit_embree_miss"], agreement["bvhq_miss_embree_hit"]
        line += f" (bvhq-only hits {only_b}, Embree-only {only_e})"
        print(line)

    bvhq_timing, paired_ratio = None, None
    if a.bvhq:
        bvhq_timing = summary(samples[-1])
        bvhq_ns = bvhq_timing["median_ns_per_ray"]
        per_round = [b / e for b, e in zip(samples[-1], samples[0])]
        paired_ratio = {"median": float(np.median(per_round)), "min": min(per_round), "max": max(per_round)}
        print(
            f"bvhq   scalar (interleaved) {bvhq_ns:9.1f} ns/ray  {bvhq_timing['mrays_per_s']:7.3f} Mrays/s  "
            f"(min {bvhq_timing['min_ns_per_ray']:.1f}, max {bvhq_timing['max_ns_per_ray']:.1f}); "
            f"bvhq/Embree per round: "
            f"median {paired_ratio['median']:.3f} (min {paired_ratio['min']:.3f}, max {paired_ratio['max']:.3f})"
        )
    elif a.bvhq_ns is not None:
        bvhq_ns = a.bvhq_ns
    else:
        bvhq_ns = bvhq_scalar_ns(a.bvhq_json, n) if a.bvhq_json else None
    ratio = bvhq_ns / timing["median_ns_per_ray"] if bvhq_ns else None
    ratio_net = bvhq_ns / net_ns if bvhq_ns and net_ns and net_ns > 0 else None
    if ratio is not None:
        line = f"ratio  bvhq/Embree = {bvhq_ns:.1f} / {timing['median_ns_per_ray']:.1f} = {ratio:.3f}"
        if ratio_net is not None:
            line += f"; against Embree minus floor {ratio_net:.3f}"
        print(line)

    if a.json:
        record = {
            "tool": "embree_trace.py",
            "version": SCRIPT_VERSION,
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "scene": a.scene,
            "scene_name": header.get("scene_name"),
            "scene_hash": h,
            "triangles": int(len(triangles)),
            "rays_file": a.rays,
            "ray_kind": kind,
            "query": query,
            "ray_params": header.get("params"),
            "rays": n,
            "hits_file": a.hits,
            "embree_version": e["version"],
            "embreex_version": embreex.__version__,
            "embree_build": build_info,
            "embree_call": f"{path}, one call per ray from embreex's EmbreeScene.run loop",
            "scene_flags": "ROBUST" if a.robust else "NONE",
            "build_quality": "MEDIUM (default)",
            "build_s": e["build_s"],
            "threads": 1 if PINNED_CPU is not None else "default",
            "pinned_cpu": PINNED_CPU,
            "warmup": a.warmup,
            "reps": a.reps,
            "embree": timing,
            "embree_thread_cpu_time": cpu_timing,
            "floor": floor,
            "floor_thread_cpu_time": floor_cpu_timing,
            "agreement": agreement,
            "bvhq_scalar_ns_per_ray": bvhq_ns,
            "bvhq_source": "interleaved runs" if a.bvhq else ("--bvhq-ns" if a.bvhq_ns else a.bvhq_json),
            "bvhq_tree": a.tree,
            "bvhq_timing": bvhq_timing,
            "ratio_per_round": paired_ratio,
            "ratio_bvhq_over_embree": ratio,
            "embree_minus_floor_ns_per_ray": net_ns,
            "embree_minus_floor_cpu_ns_per_ray": net_cpu_ns,
            "ratio_bvhq_over_embree_minus_floor": ratio_net,
            "cpu": cpu_model(),
            "logical_cpus": os.cpu_count(),
            "loadavg_before": list(load_before),
            "loadavg_after": list(os.getloadavg()),
            "python": platform.python_version(),
            "numpy": np.__version__,
        }
        with open(a.json, "a") as f:
            f.write(json.dumps(record) + "\n")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except OSError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
