"""Tests of the bvhq Python package: a tree written in NumPy (a median split) through
validate, metrics and trace; agreement with the bvhq CLI on the same files (the binary named
by BVHQ_BIN, which scripts/python_tests.sh builds); bad arrays and files as ValueError /
OSError; the kernels' hits against a brute-force NumPy ray–triangle test."""

from __future__ import annotations

import json
import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import bvhq

ZOO = ("scanned", 1000, 1)
ZOO_SPEC = "zoo:scanned:1000:1"


# ---------------------------------------------------------------------------------------------
# helpers


@pytest.fixture(scope="module")
def scene() -> bvhq.Scene:
    return bvhq.zoo(*ZOO)


def tri_boxes(scene: bvhq.Scene):
    tv = scene.vertices[scene.indices]  # (M, 3, 3) float32
    return tv.min(axis=1), tv.max(axis=1)


def median_split(scene: bvhq.Scene, leaf_size: int = 4):
    """A median-split BVH in NumPy: split at the median centroid on the widest centroid axis
    until at most `leaf_size` triangles remain. Returns (nodes, refs) structured arrays."""
    tmin, tmax = tri_boxes(scene)
    cent = (tmin.astype(np.float64) + tmax) / 2
    m = scene.triangle_count
    rows: list = [None]
    order: list = []
    stack = [(0, np.arange(m))]
    while stack:
        i, ids = stack.pop()
        lo, hi = tmin[ids].min(axis=0), tmax[ids].max(axis=0)
        if len(ids) <= leaf_size:
            rows[i] = (lo, hi, True, 0, 0, len(order), len(ids))
            order.extend(ids.tolist())
            continue
        c = cent[ids]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        srt = ids[np.argsort(c[:, axis], kind="stable")]
        h = len(srt) // 2
        left, right = len(rows), len(rows) + 1
        rows.extend([None, None])
        rows[i] = (lo, hi, False, left, right, 0, 0)
        stack.append((right, srt[h:]))
        stack.append((left, srt[:h]))
    nodes = np.zeros(len(rows), dtype=bvhq.NODE_DTYPE)
    for i, (lo, hi, leaf, l, r, f, n) in enumerate(rows):
        nodes[i] = (lo, hi, leaf, l, r, f, n)
    order_a = np.array(order, dtype=np.uint32)
    refs = np.zeros(m, dtype=bvhq.REF_DTYPE)
    refs["tri"] = order_a
    refs["min"] = tmin[order_a]
    refs["max"] = tmax[order_a]
    return nodes, refs


def numpy_sah(nodes, c_inn=1.2, c_tri=1.0):
    d = (nodes["max"] - nodes["min"]).astype(np.float64)  # extents in f32, as bvhq takes them
    area = 2 * (d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0])
    inner = area[~nodes["is_leaf"]].sum()
    leaf = (area * nodes["count"])[nodes["is_leaf"]].sum()
    return c_inn * inner / area[0], c_tri * leaf / area[0]


def brute_force(scene: bvhq.Scene, org, dirs, t_min, t_max):
    """Closest hit of every ray against every triangle (Möller–Trumbore in float64); ties go
    to the smallest triangle id. Returns (tri uint32 with MISS, t float64)."""
    tv = scene.vertices[scene.indices].astype(np.float64)
    v0, e1, e2 = tv[:, 0], tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]
    tri = np.full(len(org), bvhq.MISS, dtype=np.uint32)
    best = np.full(len(org), np.inf)
    for k in range(len(org)):
        o, d = org[k].astype(np.float64), dirs[k].astype(np.float64)
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = det != 0
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= t_min[k]) & (t <= t_max[k])
        if hit.any():
            tt = np.where(hit, t, np.inf)
            j = int(np.argmin(tt))
            tri[k], best[k] = j, tt[j]
    return tri, best


def cli_bin() -> str:
    b = os.environ.get("BVHQ_BIN")
    if not b:
        if os.environ.get("CI"):
            pytest.fail("BVHQ_BIN is not set under CI: scripts/python_tests.sh builds the CLI and sets it")
        pytest.skip("BVHQ_BIN is not set: the CLI comparison needs the bvhq binary (scripts/python_tests.sh sets it)")
    if not (os.path.isfile(b) and os.access(b, os.X_OK)):
        pytest.fail(f"BVHQ_BIN={b} is not an executable file")
    return b


def cli(*args: str) -> str:
    r = subprocess.run([cli_bin(), *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"bvhq {' '.join(args)} exited {r.returncode}: {r.stderr}"
    return r.stdout


def tree_body(path: Path) -> bytes:
    """The node and reference bytes of a .bvhq file (after the JSON header, before the check)."""
    b = path.read_bytes()
    assert b[:8] == b"BVHQTREE"
    (hlen,) = struct.unpack_from("<I", b, 12)
    return b[16 + hlen : -16]


def read_hits(path: Path):
    b = path.read_bytes()
    assert b[:8] == b"BVHQHITS"
    (hlen,) = struct.unpack_from("<I", b, 12)
    body = np.frombuffer(b[16 + hlen : -16], dtype=np.dtype([("t", "<f4"), ("tri", "<u4")]))
    return body["tri"], body["t"]


# ---------------------------------------------------------------------------------------------
# scenes


def test_zoo_scene_arrays(scene):
    assert scene.triangle_count == len(scene.indices) > 0
    assert scene.vertices.dtype == np.float32 and scene.vertices.shape == (scene.vertex_count, 3)
    assert scene.indices.dtype == np.uint32 and scene.indices.shape[1] == 3
    assert scene.source == ZOO_SPEC
    again = bvhq.Scene(scene.vertices, scene.indices.astype(np.int64), name="copy")
    assert again.hash == scene.hash
    assert not scene.vertices.flags.writeable


def test_bad_meshes_raise_value_error(scene):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    nan = v.copy()
    nan[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"vertex 2: coordinate is not finite"):
        bvhq.Scene(nan, [[0, 1, 2]])
    huge = v.copy()
    huge[1, 0] = 1e13
    with pytest.raises(ValueError, match=r"vertex 1: coordinate .* beyond"):
        bvhq.Scene(huge, [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"vertex 1: coordinate .* beyond"):
        bvhq.Scene(huge.astype(np.float64) * 1e30, [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"triangle 1: vertex index 3 is out of range"):
        bvhq.Scene(v, [[0, 1, 2], [0, 1, 3]])
    with pytest.raises(ValueError, match=r"triangle 0: vertex index -1 is negative"):
        bvhq.Scene(v, [[0, 1, -1]])
    with pytest.raises(ValueError, match=r"no triangles"):
        bvhq.Scene(v, np.zeros((0, 3), dtype=np.uint32))
    with pytest.raises(ValueError, match=r"indices: dtype float"):
        bvhq.Scene(v, [[0.0, 1.0, 2.0]])
    with pytest.raises(ValueError, match=r"vertices: dtype int"):
        bvhq.Scene(v.astype(np.int32), [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"vertices: shape \(3, 2\)"):
        bvhq.Scene(v[:, :2], [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"unknown zoo kind"):
        bvhq.zoo("no-such-kind", 1000, 1)
    with pytest.raises(ValueError, match=r"budget"):
        bvhq.zoo("scanned", 10, 1)


def test_scene_files_raise(tmp_path):
    with pytest.raises(OSError, match="cannot read"):
        bvhq.load_scene(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n")
    with pytest.raises(ValueError, match="bad.ply"):
        bvhq.load_scene(bad)


# ---------------------------------------------------------------------------------------------
# builders and trees


def test_builders_and_build(scene):
    names = [b["name"] for b in bvhq.builders()]
    for n in ["lbvh", "sweep_sah", "sbvh", "agglo", "bittner", "hill_climb", "anneal", "treelet", "streelet"]:
        assert n in names
    t = bvhq.build(scene, "sweep_sah")
    t.validate()
    info = t.info
    assert info["builder"] == "sweep_sah" and info["scene_hash"] == scene.hash
    assert info["params"] == next(b for b in bvhq.builders() if b["name"] == "sweep_sah")["params"]
    assert "kept_start_tree" in info
    m = t.metrics()
    assert m["sah"] == pytest.approx(m["sah_inner"] + m["sah_leaf"], rel=1e-12)
    assert m["epo"] == pytest.approx(m["epo_inner"] + m["epo_leaf"], rel=1e-12)
    assert m["stats"]["leaves"] == int(t.nodes["is_leaf"].sum())
    assert t.nodes.dtype == bvhq.NODE_DTYPE and t.refs.dtype == bvhq.REF_DTYPE
    assert sorted(t.refs["tri"].tolist()) == list(range(scene.triangle_count))
    # the structured arrays describe the tree completely: the same tree made from them
    again = bvhq.Tree.from_arrays(scene, t.nodes, t.refs, builder="copy")
    assert again.metrics()["sah"] == m["sah"] and again.metrics()["epo"] == m["epo"]
    s = bvhq.build(scene, "sbvh", collapse="uncapped")
    assert s.info["splits_references"] and "post_collapse" in s.info["params"]
    with pytest.raises(ValueError, match="unknown builder"):
        bvhq.build(scene, "no_such_builder")
    with pytest.raises(ValueError, match="unknown parameter 'no_such_param'"):
        bvhq.build(scene, "sweep_sah", no_such_param=1)
    key = next(iter(next(b for b in bvhq.builders() if b["name"] == "sweep_sah")["params"]))
    with pytest.raises(ValueError, match=f"'{key}'"):
        bvhq.build(scene, "sweep_sah", **{key: "not-a-number"})
    with pytest.raises(ValueError, match="costs must be finite"):
        t.metrics(c_inn=float("nan"))


def test_numpy_median_split_tree(scene):
    nodes, refs = median_split(scene)
    t = bvhq.Tree.from_arrays(scene, nodes, refs, builder="median_split", params={"leaf_size": 4}, max_leaf_size=4)
    t.validate()
    assert t.info["builder"] == "median_split" and t.info["params"] == {"leaf_size": 4}
    assert np.array_equal(t.nodes, nodes) and np.array_equal(t.refs, refs)
    m = t.metrics()
    inner, leaf = numpy_sah(nodes)
    assert m["sah_inner"] == pytest.approx(inner, rel=1e-12)
    assert m["sah_leaf"] == pytest.approx(leaf, rel=1e-12)
    assert m["stats"]["nodes"] == len(nodes) and m["stats"]["max_leaf_size"] <= 4
    assert m["epo"] > 0 and m["eq2"] >= m["epo"]
    # a worse tree by construction than the SAH sweep
    assert m["sah"] > bvhq.build(scene, "sweep_sah").metrics()["sah"]
    r = bvhq.rays(scene, "primary", res=(16, 12))
    res = t.trace(r, counters=True, reps=1, warmup=0)
    assert res.counters is not None and len(res.counters.leaves) == len(r)
    assert res.lcv == pytest.approx(float(np.std(res.counters.leaves.astype(np.float64))), rel=1e-12)
    assert res.ns_per_ray is not None and res.ns_per_ray > 0
    ref = bvhq.build(scene, "sweep_sah").trace(r, reps=0)
    assert np.array_equal(res.hits.tri, ref.hits.tri) and np.array_equal(res.hits.t, ref.hits.t)
    assert ref.ns_per_ray is None


def edited(nodes, refs, which, field, i, value):
    """Copies of (nodes, refs) with `which`[field][i] = value."""
    n, r = nodes.copy(), refs.copy()
    (n if which == "nodes" else r)[field][i] = value
    return n, r


def test_bad_tree_arrays_raise_value_error(scene):
    nodes, refs = median_split(scene)
    inner = int(np.argmax(~nodes["is_leaf"][1:])) + 1  # an inner node below the root
    leaf = int(np.argmax(nodes["is_leaf"]))

    def check(n, r, pattern):
        with pytest.raises(ValueError, match=pattern):
            bvhq.Tree.from_arrays(scene, n, r)

    check(*edited(nodes, refs, "nodes", "left", 0, 10**6), r"node 0: child index 1000000 out of range")
    check(*edited(nodes, refs, "nodes", "right", inner, 0), r"node 0 is reached more than once")
    check(*edited(nodes, refs, "nodes", "left", inner, nodes["right"][0]), r"reached more than once")
    check(*edited(nodes, refs, "nodes", "left", inner, inner), rf"node {inner} is reached more than once")
    nan_box = nodes.copy()
    nan_box["min"][inner][1] = np.nan
    check(nan_box, refs, rf"node {inner}: box is empty or not finite")
    nan_ref = refs.copy()
    nan_ref["max"][3][0] = np.nan
    check(nodes, nan_ref, r"reference 3: box is empty or not finite")
    check(*edited(nodes, refs, "nodes", "count", leaf, 10**6), rf"leaf {leaf}: reference range past the array")
    check(*edited(nodes, refs, "refs", "tri", 5, 10**6), r"reference 5: triangle id 1000000 out of range")
    shrunk = nodes.copy()
    shrunk["max"][leaf] = shrunk["min"][leaf]
    check(shrunk, refs, rf"not inside")
    check(nodes, refs[:-1], r"reference range past the array|not referenced")
    check(nodes[:0], refs, r"no nodes")
    # wrong dtypes and shapes
    f64 = np.dtype([(n, "<f8", (3,)) if n in ("min", "max") else (n, nodes.dtype[n]) for n in nodes.dtype.names])
    check(nodes.astype(f64), refs, r"nodes: field 'min' has dtype")
    check(np.zeros((len(nodes), 8), dtype=np.float32), refs, r"nodes: dtype float32 is not structured")
    check(nodes[["min", "max", "is_leaf", "left", "right", "first"]], refs, r"nodes: no field 'count'")
    check(nodes.reshape(1, -1), refs, r"nodes: shape")
    check(nodes.tolist(), refs, r"expected a NumPy structured array")
    signed = np.dtype([(n, "<i8") if n == "left" else (n, nodes.dtype[n]) for n in nodes.dtype.names])
    neg = nodes.astype(signed)
    neg["left"][0] = -1
    check(neg, refs, r"nodes: node 0: left = -1 is out of range")
    with pytest.raises(ValueError, match=r"params: not JSON"):
        bvhq.Tree.from_arrays(scene, nodes, refs, params={"f": object()})
    with pytest.raises(ValueError, match=r"leaf \d+ holds \d+ triangles, limit 1"):
        bvhq.Tree.from_arrays(scene, nodes, refs, max_leaf_size=1)
    other = bvhq.zoo("scanned", 1000, 2)
    with pytest.raises(ValueError):
        bvhq.Tree.from_arrays(other, nodes, refs)


def test_save_and_load_tree(scene, tmp_path):
    nodes, refs = median_split(scene)
    t = bvhq.Tree.from_arrays(scene, nodes, refs, builder="median_split")
    p = tmp_path / "median.bvhq"
    t.save(p)
    back = bvhq.load_tree(p, scene)
    assert back.info == t.info and np.array_equal(back.nodes, nodes) and np.array_equal(back.refs, refs)
    assert back.metrics() == t.metrics()
    with pytest.raises(OSError, match="cannot read"):
        bvhq.load_tree(tmp_path / "missing.bvhq", scene)
    with pytest.raises(OSError, match="cannot write"):
        t.save(tmp_path / "no-such-dir" / "x.bvhq")
    corrupt = tmp_path / "corrupt.bvhq"
    b = bytearray(p.read_bytes())
    b[-40] ^= 0xFF
    corrupt.write_bytes(bytes(b))
    with pytest.raises(ValueError, match="corrupt.bvhq"):
        bvhq.load_tree(corrupt, scene)
    (tmp_path / "short.bvhq").write_bytes(b"BVHQTREE")
    with pytest.raises(ValueError, match="short.bvhq"):
        bvhq.load_tree(tmp_path / "short.bvhq", scene)
    with pytest.raises(ValueError, match="built for scene"):
        bvhq.load_tree(p, bvhq.zoo("scanned", 1000, 2))


# ---------------------------------------------------------------------------------------------
# rays and tracing


def test_rays_arrays_and_files(scene, tmp_path):
    r = bvhq.rays(scene, "diffuse", res=(16, 12), spp=2, seed=7)
    assert r.kind == "diffuse" and r.query == "closest" and r.params["seed"] == 7 and r.params["spp"] == 2
    n = len(r)
    assert r.org.shape == (n, 3) and r.dir.shape == (n, 3) and r.t_min.shape == (n,) and r.t_max.shape == (n,)
    assert r.org.dtype == np.float32 and np.allclose(np.linalg.norm(r.dir, axis=1), 1, atol=1e-5)
    p = tmp_path / "d.rays"
    r.save(p)
    back = bvhq.load_rays(p)
    assert back.header == r.header
    for a, b in [(back.org, r.org), (back.dir, r.dir), (back.t_min, r.t_min), (back.t_max, r.t_max)]:
        assert np.array_equal(a, b)
    s = bvhq.rays(scene, "shadow", res=(8, 6))
    assert s.query == "any"
    with pytest.raises(ValueError, match="kind"):
        bvhq.rays(scene, "sideways")
    with pytest.raises(ValueError, match="spp"):
        bvhq.rays(scene, spp=0)
    with pytest.raises(ValueError, match="res width"):
        bvhq.rays(scene, res=(-1, 4))
    with pytest.raises(ValueError, match="is more than max_rays=100000000"):
        bvhq.rays(scene, "diffuse", res=(16384, 16384), spp=4096)
    with pytest.raises(ValueError, match="no viewpoint"):
        bvhq.rays(scene, viewpoints=["nowhere"])
    with pytest.raises(OSError, match="cannot read"):
        bvhq.load_rays(tmp_path / "missing.rays")
    (tmp_path / "bad.rays").write_bytes(b"BVHQRAYS" + b"\0" * 40)
    with pytest.raises(ValueError, match="bad.rays"):
        bvhq.load_rays(tmp_path / "bad.rays")
    with pytest.raises(ValueError, match="rays"):
        bvhq.build(bvhq.zoo("scanned", 1000, 2), "lbvh").trace(r)


@pytest.mark.parametrize("kind", ["primary", "diffuse"])
def test_trace_hits_equal_brute_force_and_kernels(kind):
    scene = bvhq.zoo("city", 1000, 1)  # buildings: diffuse bounces hit other buildings
    nodes, refs = median_split(scene)
    t = bvhq.Tree.from_arrays(scene, nodes, refs)
    r = bvhq.rays(scene, kind, res=(20, 15), spp=1, seed=3)
    scalar = t.trace(r, kernel="scalar", reps=0)
    simd = t.trace(r, kernel="simd", reps=0)
    assert np.array_equal(scalar.hits.tri, simd.hits.tri)
    assert np.array_equal(scalar.hits.t, simd.hits.t)
    for w in (8, 16):
        other = t.trace(r, kernel="simd", width=w, variant="speculative", reps=0)
        assert np.array_equal(other.hits.tri, scalar.hits.tri)
    tri, tt = brute_force(scene, r.org, r.dir, r.t_min, r.t_max)
    hit = tri != bvhq.MISS
    assert hit.sum() > len(r) // 10, "the rays should hit the scene"
    assert np.array_equal(scalar.hits.tri, tri), f"{int((scalar.hits.tri != tri).sum())} rays differ"
    np.testing.assert_allclose(scalar.hits.t[hit], tt[hit], rtol=1e-6)
    with pytest.raises(ValueError, match="kernel"):
        t.trace(r, kernel="gpu")
    with pytest.raises(ValueError, match="width"):
        t.trace(r, kernel="simd", width=12)


# ---------------------------------------------------------------------------------------------
# agreement with the CLI


def test_numpy_tree_file_agrees_with_cli(scene, tmp_path):
    nodes, refs = median_split(scene)
    t = bvhq.Tree.from_arrays(scene, nodes, refs, builder="median_split", params={"leaf_size": 4})
    p = tmp_path / "median.bvhq"
    t.save(p)
    out = cli("validate", str(p))
    assert "valid" in out
    printed = json.loads(cli("metrics", str(p), "--json"))
    assert printed["metrics"] == t.metrics()
    assert printed["info"] == t.info
    printed = json.loads(cli("metrics", str(p), "--json", "--c-inn", "3", "--c-tri", "0.5"))
    assert printed["metrics"] == t.metrics(c_inn=3, c_tri=0.5)
    # the same rays and the same hits as the CLI's tracer on this file
    rp = tmp_path / "p.rays"
    cli("rays", ZOO_SPEC, "--kind", "primary", "--res", "20x15", "--seed", "3", "--out", str(rp))
    cli_rays = bvhq.load_rays(rp)
    mine = bvhq.rays(scene, "primary", res=(20, 15), seed=3)
    assert np.array_equal(cli_rays.org, mine.org) and np.array_equal(cli_rays.dir, mine.dir)
    hp = tmp_path / "p.hits"
    cli("trace", str(p), "--rays", str(rp), "--kernel", "scalar", "--reps", "1", "--warmup", "0", "--hits", str(hp))
    tri, tt = read_hits(hp)
    res = t.trace(cli_rays, reps=0)
    assert np.array_equal(res.hits.tri, tri) and np.array_equal(res.hits.t, tt)


def test_cli_tree_agrees_with_python(scene, tmp_path):
    p = tmp_path / "sweep.bvhq"
    cli("build", ZOO_SPEC, "--builder", "sweep_sah", "--out", str(p))
    loaded = bvhq.load_tree(p, scene)
    built = bvhq.build(scene, "sweep_sah")
    assert loaded.info == built.info
    assert np.array_equal(loaded.nodes, built.nodes) and np.array_equal(loaded.refs, built.refs)
    assert json.loads(cli("metrics", str(p), "--json"))["metrics"] == built.metrics()
    mine = tmp_path / "mine.bvhq"
    built.save(mine)
    assert tree_body(mine) == tree_body(p)


def shared_scene(name: str) -> Path:
    """A mesh of the shared scene folder beside the repository; missing fails under CI."""
    p = Path(__file__).resolve().parents[3].parent / "shared" / "scenes" / name
    if not p.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{p} is missing (the shared scenes are required under CI)")
        pytest.skip(f"{p} is missing: the shared scenes are not here")
    return p


def test_shared_scene_file_agrees_with_cli(tmp_path):
    p = shared_scene("tinybvh-bunny.ply")
    scene = bvhq.load_scene(p)
    assert scene.info == json.loads(cli("scenes", "info", str(p), "--json"))
    assert [v["name"] for v in scene.viewpoints] == scene.info["viewpoints"]
    t = bvhq.build(scene, "lbvh")
    out = tmp_path / "bunny.bvhq"
    t.save(out)  # records the scene file, so the CLI needs no --scene
    assert json.loads(cli("metrics", str(out), "--json"))["metrics"] == t.metrics()


def test_threads_share_a_tree(scene):
    """Trace and metrics release the GIL; threads using one tree get the single-thread results."""
    from concurrent.futures import ThreadPoolExecutor

    t = bvhq.build(scene, "sweep_sah")
    r = bvhq.rays(scene, "diffuse", res=(16, 12), spp=2)
    want = t.trace(r, reps=0)
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda k: t.trace(r, kernel=k, reps=0), ["scalar", "simd", "scalar", "simd"]))
        metrics = list(pool.map(lambda _: t.metrics(), range(2)))
    for g in got:
        assert np.array_equal(g.hits.tri, want.hits.tri) and np.array_equal(g.hits.t, want.hits.t)
    assert metrics[0] == metrics[1] == t.metrics()


def test_python_tree_exports_and_imports_through_the_cli(scene, tmp_path):
    """A tree saved from Python, exported to JSON and imported by the CLI is the same file."""
    nodes, refs = median_split(scene)
    t = bvhq.Tree.from_arrays(scene, nodes, refs, builder="median_split", params={"leaf_size": 4})
    p = tmp_path / "median.bvhq"
    t.save(p)
    cli("export", str(p), "--json", str(tmp_path / "median.json"))
    exported = json.loads((tmp_path / "median.json").read_text())
    assert exported["info"] == t.info and exported["metrics"] == t.metrics()
    cli("import", str(tmp_path / "median.json"), "--out", str(tmp_path / "back.bvhq"))
    assert (tmp_path / "back.bvhq").read_bytes() == p.read_bytes()


# ---------------------------------------------------------------------------------------------
# the study

STUDY = dict(res=(16, 12), spp=1, reps=1)


def as_records(rows):
    return rows.to_dict("records") if hasattr(rows, "to_dict") else rows


def test_study_measures_python_trees_beside_builders(scene, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pandas", None)  # no pandas: a list of dicts
    nodes, refs = median_split(scene)
    mine = bvhq.Tree.from_arrays(scene, nodes, refs, builder="median_split", params={"leaf_size": 4})
    out = tmp_path / "s"
    rows = bvhq.study([ZOO_SPEC], builders=["binned_sah"], trees={"median": mine}, out=out, **STUDY)
    assert isinstance(rows, list)
    assert sorted(r["builder"] for r in rows) == ["binned_sah", "file:median"]
    row = next(r for r in rows if r["builder"] == "file:median")
    params = json.loads(row["builder_params"])
    assert params["builder"] == "median_split" and params["params"] == {"leaf_size": 4}
    assert len(params["file_hash"]) == 32
    assert row["sah"] == mine.metrics()["sah"] and row["epo"] == mine.metrics()["epo"]
    assert row["scene_hash"] == scene.hash and row["kernel"] == "scalar" and row["rotation_deg"] == 0
    assert row["rays"] > 0 and row["ns_per_ray"] > 0
    assert list(rows[0]) == list(row)  # the columns of results.csv, in order
    assert list(row)[:3] == ["program_version", "build_id", "scene"]
    config = json.loads((out / "config.json").read_text())
    assert config["trees"][0]["name"] == "file:median" and config["rays"]["width"] == 16
    # the same tree as a file, in a list, on a Scene object; a re-run into `out` measures nothing new
    p = tmp_path / "median.bvhq"
    mine.save(p)
    again = bvhq.study(scene, builders="binned_sah", trees=[p], out=out, **STUDY)
    assert sorted(r["builder"] for r in again) == ["binned_sah", "file:median"]
    assert {r["ns_per_ray"] for r in again} == {r["ns_per_ray"] for r in rows}
    # wide trees: the Python tree is collapsed and traced by the 4-wide kernel too
    wide = bvhq.study(scene, builders="binned_sah", trees=[p], out=out, widths=[2, 4], **STUDY)
    assert sorted((r["builder"], r["kernel"]) for r in wide) == [
        ("binned_sah", "scalar"), ("binned_sah", "wide4"), ("file:median", "scalar"), ("file:median", "wide4")
    ]
    w = next(r for r in wide if r["builder"] == "file:median" and r["kernel"] == "wide4")
    assert w["tree_width"] == 4 and w["sah"] == mine.metrics()["sah"] and w["wide_sah"] > 0
    assert json.loads(w["wide_collapse"])["collapse"] == "dp"
    # with pandas (a stand-in module), a DataFrame of the same rows and columns
    made = {}

    class FakePandas:
        @staticmethod
        def DataFrame(data, columns=None):
            made["rows"], made["columns"] = data, columns
            return "frame"

    monkeypatch.setitem(sys.modules, "pandas", FakePandas)
    assert bvhq.study(ZOO_SPEC, builders=["binned_sah"], out=out, **STUDY) == "frame"
    assert made["columns"] == list(made["rows"][0]) and made["columns"][:2] == ["program_version", "build_id"]


def test_study_refuses_bad_input(scene):
    other = bvhq.build(bvhq.zoo("scanned", 1000, 2), "lbvh")
    with pytest.raises(ValueError, match=r"lbvh\.bvhq: built for scene .* not among the study's scenes"):
        bvhq.study([ZOO_SPEC], builders=["binned_sah"], trees=[other], **STUDY)
    with pytest.raises(ValueError, match=r"unknown option 'no_such' \(options: .*layout_test"):
        bvhq.study(ZOO_SPEC, builders=["binned_sah"], no_such=1, **STUDY)
    with pytest.raises(ValueError, match="made from arrays"):
        bvhq.study(bvhq.Scene(scene.vertices, scene.indices), builders=["lbvh"], **STUDY)
    with pytest.raises(ValueError, match="unknown builder"):
        bvhq.study(ZOO_SPEC, builders=["no_such_builder"], **STUDY)
    with pytest.raises(ValueError, match="unknown kernel 'gpu'"):
        bvhq.study(ZOO_SPEC, builders=["lbvh"], kernels="gpu", **STUDY)
    with pytest.raises(ValueError, match=r"widths \[4, 8\]: each must be 2, 4 or 8, and 2 must be among them"):
        bvhq.study(ZOO_SPEC, builders=["lbvh"], widths=[4, 8], **STUDY)
    with pytest.raises(ValueError, match="wide_collapse"):
        bvhq.study(ZOO_SPEC, builders=["lbvh"], wide_collapse="best", **STUDY)
    with pytest.raises(ValueError, match="trees: expected a bvhq.Tree or a path"):
        bvhq.study(ZOO_SPEC, builders=["lbvh"], trees=[42], **STUDY)
    with pytest.raises(ValueError, match="trees: name 'a/b'"):
        bvhq.study(ZOO_SPEC, builders=["lbvh"], trees={"a/b": other}, **STUDY)
