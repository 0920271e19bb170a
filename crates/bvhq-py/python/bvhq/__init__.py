"""bvhq from Python: scenes, BVH builders, the quality metrics of Aila, Karras & Laine
("On Quality Metrics of Bounding Volume Hierarchies", HPG 2013: SAH, EPO, LCV), rays and
the trace kernels, with NumPy arrays in and out.

The compiled module ``bvhq._bvhq`` does the work (the same Rust crates as the ``bvhq`` CLI,
so a tree saved here is byte-for-byte the format the CLI reads and writes); this module
checks array dtypes and shapes, packs trees into the structured dtypes :data:`NODE_DTYPE`
and :data:`REF_DTYPE`, and turns the records into dicts.

Errors: bad input (arrays, parameters, malformed files, invalid trees) raises ``ValueError``
with a message naming the place (``vertex 3``, ``node 5``, ``reference 2``); a file that
cannot be read or written raises ``OSError``. Building, metrics, ray generation, tracing and
the study release the GIL.

:func:`study` runs the CLI's ``bvhq study`` in-process (the same Rust library, not a
subprocess): builders and trees made here (:class:`Tree`) measured side by side, the rows
returned as a pandas ``DataFrame`` when pandas is installed, else as a list of dicts.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from . import _bvhq

__all__ = [
    "C_INN",
    "C_TRI",
    "MISS",
    "NODE_DTYPE",
    "REF_DTYPE",
    "Counters",
    "Hits",
    "Rays",
    "Scene",
    "TraceResult",
    "Tree",
    "build",
    "builders",
    "load_rays",
    "load_scene",
    "load_tree",
    "open_scene",
    "rays",
    "study",
    "zoo",
    "zoo_kinds",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Default cost of an inner node in the SAH and EPO (the paper's 1.2).
C_INN: float = _bvhq.C_INN
#: Default cost of a triangle test in the SAH and EPO (the paper's 1.0).
C_TRI: float = _bvhq.C_TRI
#: The triangle id of a ray that hits nothing.
MISS: int = 0xFFFFFFFF

#: One tree node. ``min``/``max``: the box. Inner nodes (``is_leaf`` False) use ``left`` and
#: ``right`` (child node indices); leaves use ``first`` and ``count`` (a range of the reference
#: array). The unused pair is 0 in arrays bvhq returns and ignored in arrays given to it.
NODE_DTYPE = np.dtype(
    [
        ("min", "<f4", (3,)),
        ("max", "<f4", (3,)),
        ("is_leaf", "?"),
        ("left", "<u4"),
        ("right", "<u4"),
        ("first", "<u4"),
        ("count", "<u4"),
    ]
)

#: One reference: a triangle id and the box of the (part of the) triangle a leaf holds.
REF_DTYPE = np.dtype([("tri", "<u4"), ("min", "<f4", (3,)), ("max", "<f4", (3,))])

_U32_MAX = 0xFFFFFFFF
_MAX_COORDINATE = 1e12


def _path(path: PathLike, what: str) -> str:
    """A path argument as a string; ``ValueError`` naming ``what`` for anything else."""
    try:
        return os.fspath(path)
    except TypeError:
        raise ValueError(f"{what}: expected a path, got {type(path).__name__}") from None


def _uint(name: str, value: Any, bits: int = 32) -> int:
    """An integer argument in 0 .. 2**bits - 1 (bools refused); ``ValueError`` naming it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    v = int(value)
    if not 0 <= v < 1 << bits:
        raise ValueError(f"{name}: {v} is out of range (0 ..= {(1 << bits) - 1})")
    return v


def _readonly(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only (arrays bvhq returns are never written to)."""
    a.flags.writeable = False
    return a


# ---------------------------------------------------------------------------------------------
# Scenes


def _vertices(vertices: Any) -> np.ndarray:
    """Vertices as contiguous float32 (N, 3); coordinates beyond ±1e12 refused before the cast."""
    v = np.asarray(vertices)
    if v.dtype.kind != "f":
        raise ValueError(f"vertices: dtype {v.dtype}, expected float32 (or another float type)")
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: shape {v.shape}, expected (N, 3)")
    if v.dtype != np.float32:
        # Beyond ±1e12 would be refused anyway; say so before the cast turns it into inf.
        with np.errstate(invalid="ignore"):
            big = np.isfinite(v) & (np.abs(v) > _MAX_COORDINATE)
        if big.any():
            i = int(np.argwhere(big)[0][0])
            raise ValueError(
                f"<numpy>: vertex {i}: coordinate {v[i].tolist()} is beyond ±1e12 (bvhq's bound that keeps "
                "box areas and SAH sums finite in f32)"
            )
    return np.ascontiguousarray(v, dtype=np.float32)


def _indices(indices: Any) -> np.ndarray:
    """Triangle indices as contiguous uint32 (M, 3); negative or too large values refused."""
    i = np.asarray(indices)
    if i.dtype.kind not in "iu":
        raise ValueError(f"indices: dtype {i.dtype}, expected uint32 (or another integer type)")
    if i.ndim != 2 or i.shape[1] != 3:
        raise ValueError(f"indices: shape {i.shape}, expected (M, 3)")
    if i.size and i.dtype.kind == "i" and i.min() < 0:
        t = int(np.argwhere(i < 0)[0][0])
        raise ValueError(f"<numpy>: triangle {t}: vertex index {int(i[t][(i[t] < 0).argmax()])} is negative")
    if i.size and i.max() > _U32_MAX:
        t = int(np.argwhere(i > _U32_MAX)[0][0])
        raise ValueError(f"<numpy>: triangle {t}: vertex index {int(i[t].max())} is out of range")
    return np.ascontiguousarray(i, dtype=np.uint32)


class Scene:
    """A checked triangle mesh: float32 vertices (N, 3), uint32 triangle indices (M, 3),
    named viewpoints (generated around the bounds unless the file has them) and a content
    hash that trees and ray sets record.

    ``Scene(vertices, indices, name="numpy")`` checks the mesh with ``Scene::try_new``:
    finite coordinates within ±1e12, every index in range, at least one triangle. A bad
    mesh raises ``ValueError`` naming the first bad vertex or triangle. Float64 vertices are
    rounded to float32 and any integer index type is accepted (negative indices are refused).
    """

    __slots__ = ("_s", "_vertices", "_indices")

    def __init__(self, vertices: Any, indices: Any, name: str = "numpy") -> None:
        """See the class documentation."""
        if not isinstance(name, str):
            raise ValueError(f"name: expected a string, got {name!r}")
        self._s = _bvhq.Scene(_vertices(vertices), _indices(indices), name)
        self._vertices: Optional[np.ndarray] = None
        self._indices: Optional[np.ndarray] = None

    @classmethod
    def _wrap(cls, raw: Any) -> "Scene":
        """Wraps an object of the compiled module (no copy)."""
        s = cls.__new__(cls)
        s._s = raw
        s._vertices = None
        s._indices = None
        return s

    @property
    def vertices(self) -> np.ndarray:
        """The vertices, float32 (N, 3), read-only."""
        if self._vertices is None:
            self._vertices = _readonly(self._s.vertices())
        return self._vertices

    @property
    def indices(self) -> np.ndarray:
        """The triangles' vertex indices, uint32 (M, 3), read-only."""
        if self._indices is None:
            self._indices = _readonly(self._s.indices())
        return self._indices

    @property
    def triangle_count(self) -> int:
        """Number of triangles (M)."""
        return self._s.triangle_count

    @property
    def vertex_count(self) -> int:
        """Number of vertices (N)."""
        return self._s.vertex_count

    @property
    def name(self) -> str:
        """Short name (``stanford-dragon``, ``city``, or the name given)."""
        return self._s.name

    @property
    def source(self) -> str:
        """Where the scene came from: a file path, ``zoo:KIND:BUDGET:SEED`` or ``<numpy>``."""
        return self._s.source

    @property
    def hash(self) -> str:
        """Content hash of the mesh (blake3 of positions and indices, 32 hex digits)."""
        return self._s.hash

    @property
    def info(self) -> Dict[str, Any]:
        """Metadata as ``bvhq scenes info --json`` prints it (counts, bounds, total area, viewpoints,
        ``shape`` statistics)."""
        return json.loads(self._s.info_json())

    @property
    def viewpoints(self) -> List[Dict[str, Any]]:
        """The cameras: name, eye, target, up, fov_y_deg."""
        return json.loads(self._s.viewpoints_json())

    def __repr__(self) -> str:
        """A short description for the REPL."""
        return f"Scene({self.name!r}, {self.triangle_count} triangles, hash {self.hash})"


def load_scene(path: PathLike) -> Scene:
    """Loads a scene file (binary/ASCII PLY, OBJ, glTF/GLB; ``NAME.views.json`` beside it
    gives the viewpoints). ``OSError`` when it cannot be read, ``ValueError`` (naming the
    file and the place) when it is malformed."""
    return Scene._wrap(_bvhq.load_scene(_path(path, "path")))


def open_scene(spec: PathLike) -> Scene:
    """A scene from a file path or a ``zoo:KIND[:BUDGET[:SEED]]`` spec, as the CLI opens it."""
    return Scene._wrap(_bvhq.open_scene(_path(spec, "spec")))


def zoo_kinds() -> List[Dict[str, Any]]:
    """The procedural zoo scene kinds: name, family, summary, default_budget."""
    return json.loads(_bvhq.zoo_kinds_json())


def zoo(kind: str, budget: Optional[int] = None, seed: int = 1) -> Scene:
    """Generates the zoo scene ``zoo:KIND:BUDGET:SEED`` (about ``budget`` triangles, default
    the kind's own; deterministic in ``seed``)."""
    if not isinstance(kind, str):
        raise ValueError(f"kind: expected a string, got {kind!r}")
    if budget is None:
        known = {k["name"]: k["default_budget"] for k in zoo_kinds()}
        if kind not in known:
            raise ValueError(f"unknown zoo kind '{kind}' (kinds: {', '.join(known)})")
        budget = known[kind]
    budget = _uint("budget", budget, 63)
    seed = _uint("seed", seed, 64)
    return Scene._wrap(_bvhq.open_scene(f"zoo:{kind}:{budget}:{seed}"))


# ---------------------------------------------------------------------------------------------
# Builders and trees


def builders() -> List[Dict[str, Any]]:
    """Every registered builder: ``name``, ``summary``, ``paper`` and ``params`` (its full
    default parameter set), as ``bvhq builders --json`` prints them."""
    return json.loads(_bvhq.builders_json())


def _param_value(v: Any) -> str:
    """A builder parameter value as the ``value`` of the CLI's ``--param key=value``."""
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, (int, float, np.integer, np.floating)):
        return json.dumps(v.item() if isinstance(v, np.generic) else v)
    raise ValueError(f"parameter value {v!r}: expected a string, number, bool or None")


def build(scene: Scene, builder: str, collapse: Union[None, str, int] = None, **params: Any) -> "Tree":
    """Builds a tree of ``scene`` with a registered builder (see :func:`builders`).

    ``params`` override the builder's defaults (``max_leaf_size=4``); each is passed to
    ``bvhq_build::make_builder`` as a ``key=value`` string, so values are what the CLI's
    ``--param`` takes. ``collapse``: the SAH leaf collapse post-pass (None, ``"uncapped"``
    or a maximum leaf size), recorded in the tree's parameters as ``post_collapse``. An
    unknown builder, parameter or bad value raises ``ValueError``. The tree is validated.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a bvhq.Scene, got {type(scene).__name__}")
    if not isinstance(builder, str):
        raise ValueError(f"builder: expected a name, got {builder!r}")
    kv = [(str(k), _param_value(v)) for k, v in params.items()]
    if collapse is not None:
        if isinstance(collapse, (int, np.integer)) and not isinstance(collapse, bool):
            collapse = str(int(collapse))
        elif not isinstance(collapse, str):
            raise ValueError(f"collapse {collapse!r}: expected None, 'uncapped' or a leaf size")
    return Tree._wrap(_bvhq.build(scene._s, builder, kv, collapse), scene)


def _field(arr: np.ndarray, what: str, name: str, kind: str) -> np.ndarray:
    """The column ``name`` of a structured array, its dtype checked against ``kind`` (box, bool, index)."""
    names = arr.dtype.names or ()
    if name not in names:
        raise ValueError(f"{what}: no field '{name}' (fields: {', '.join(names)}; use bvhq.{what.upper()[:-1]}_DTYPE)")
    col = arr[name]
    ft = arr.dtype.fields[name][0]
    if kind == "box":
        if ft.base != np.float32 or ft.shape != (3,):
            raise ValueError(f"{what}: field '{name}' has dtype {ft}, expected ('<f4', (3,))")
    elif kind == "bool":
        if ft != np.bool_:
            raise ValueError(f"{what}: field '{name}' has dtype {ft}, expected bool")
    elif kind == "index":
        if ft.kind not in "iu" or ft.shape != ():
            raise ValueError(f"{what}: field '{name}' has dtype {ft}, expected uint32")
    return col


def _index_column(col: np.ndarray, use: np.ndarray, what: str, item: str, name: str) -> np.ndarray:
    """An integer column as uint32, with out-of-range values refused where they are used."""
    if col.dtype.kind == "i" or col.dtype.itemsize > 4:
        bad = use & ((col < 0) | (col > _U32_MAX))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{what}: {item} {i}: {name} = {int(col[i])} is out of range (0 ..= {_U32_MAX})")
    return np.where(use, col, 0).astype(np.uint32)


def _structured(arr: Any, what: str) -> np.ndarray:
    """``arr`` if it is a one-dimensional structured NumPy array, else ``ValueError``."""
    if not isinstance(arr, np.ndarray):
        raise ValueError(f"{what}: expected a NumPy structured array, got {type(arr).__name__}")
    if arr.dtype.names is None:
        raise ValueError(f"{what}: dtype {arr.dtype} is not structured; use bvhq.{what.upper()[:-1]}_DTYPE")
    if arr.ndim != 1:
        raise ValueError(f"{what}: shape {arr.shape}, expected one dimension")
    return arr


def _boxes(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Box corners as one contiguous float32 (N, 2, 3) array: [min, max]."""
    return np.ascontiguousarray(np.stack([lo, hi], axis=1), dtype=np.float32)


class Hits(NamedTuple):
    """Closest or any hit per ray: ``tri`` uint32 (``MISS`` for none) and ``t`` float32 (the
    ray's ``t_max`` for a miss). For any-hit rays (shadow, AO) ``tri`` is the first occluder
    found, which may differ between kernels; whether a ray is occluded does not."""

    tri: np.ndarray
    t: np.ndarray


class Counters(NamedTuple):
    """Per-ray work of the traversal, uint32 each: inner nodes visited, leaves visited,
    triangles tested."""

    inner: np.ndarray
    leaves: np.ndarray
    tris: np.ndarray


class TraceResult:
    """What :meth:`Tree.trace` returns.

    - ``hits``: :class:`Hits` (``tri``, ``t``),
    - ``counters``: :class:`Counters` or None (``counters=False``),
    - ``lcv``: the leaf count variability (standard deviation of leaves visited per ray),
      or None without counters,
    - ``ns_per_ray``: the median over the timed runs (None when ``reps=0``),
    - ``timing``: every timed run and its summary (dict) or None,
    - ``simd_stats``: lockstep statistics of the SIMD kernel (dict) or None,
    - ``kernel``: the kernel's name (``scalar``, ``simd32_while_while_avx2``).
    """

    __slots__ = ("hits", "counters", "lcv", "ns_per_ray", "timing", "simd_stats", "kernel")

    def __init__(self, hits: Hits, counters: Optional[Counters], lcv: Optional[float],
                 timing: Optional[Dict[str, Any]], simd_stats: Optional[Dict[str, Any]], kernel: str) -> None:
        """See the class documentation."""
        self.hits = hits
        self.counters = counters
        self.lcv = lcv
        self.timing = timing
        self.ns_per_ray: Optional[float] = None if timing is None else float(timing["median_ns_per_ray"])
        self.simd_stats = simd_stats
        self.kernel = kernel

    def __repr__(self) -> str:
        """A short description for the REPL."""
        n = len(self.hits.tri)
        hit = int((self.hits.tri != MISS).sum())
        return f"TraceResult({self.kernel}, {n} rays, {hit} hit, lcv={self.lcv}, ns_per_ray={self.ns_per_ray})"


class Tree:
    """A binary BVH over a scene: ``nodes`` (:data:`NODE_DTYPE`, root at 0) over ``refs``
    (:data:`REF_DTYPE`), and ``info`` (builder, parameters, scene name and hash, ...).

    Made by :func:`build`, :func:`load_tree` or :meth:`Tree.from_arrays`; always valid for
    its scene (every invariant of ``Bvh::validate`` holds).
    """

    __slots__ = ("_t", "scene", "_nodes", "_refs")

    def __init__(self) -> None:
        """Not for direct use: see the class documentation."""
        raise TypeError("make a Tree with bvhq.build, bvhq.load_tree or bvhq.Tree.from_arrays")

    @classmethod
    def _wrap(cls, raw: Any, scene: Scene) -> "Tree":
        """Wraps an object of the compiled module (no copy)."""
        t = cls.__new__(cls)
        t._t = raw
        t.scene = scene
        t._nodes = None
        t._refs = None
        return t

    @classmethod
    def from_arrays(
        cls,
        scene: Scene,
        nodes: np.ndarray,
        refs: np.ndarray,
        builder: str = "user",
        params: Optional[Mapping[str, Any]] = None,
        max_leaf_size: Optional[int] = None,
        splits_references: bool = False,
    ) -> "Tree":
        """The user's own tree from structured arrays: ``nodes`` with the fields of
        :data:`NODE_DTYPE` (``min``, ``max`` float32 (3,), ``is_leaf`` bool, ``left``,
        ``right``, ``first``, ``count`` integers; other fields are ignored) and ``refs`` with
        the fields of :data:`REF_DTYPE`. The root is node 0.

        ``builder`` and ``params`` (a JSON-serialisable dict) are recorded in ``info`` and in
        saved files; ``max_leaf_size`` (checked when given) and ``splits_references`` (allow
        several references per triangle, as SBVH makes) are the limits ``validate`` applies.

        Raises ``ValueError`` for a wrong dtype or shape, an index out of range, a node
        reached twice (cycles, shared subtrees), an unreachable node, a non-finite or empty
        box, a child outside its parent, a reference outside its leaf or its triangle, a
        triangle missing or duplicated: the message names the node or reference.
        """
        if not isinstance(scene, Scene):
            raise ValueError(f"scene: expected a bvhq.Scene, got {type(scene).__name__}")
        nodes = _structured(nodes, "nodes")
        refs = _structured(refs, "refs")
        lo = _field(nodes, "nodes", "min", "box")
        hi = _field(nodes, "nodes", "max", "box")
        leaf = np.ascontiguousarray(_field(nodes, "nodes", "is_leaf", "bool"), dtype=np.bool_)
        cols = {n: _field(nodes, "nodes", n, "index") for n in ("left", "right", "first", "count")}
        left = _index_column(cols["left"], ~leaf, "nodes", "node", "left")
        right = _index_column(cols["right"], ~leaf, "nodes", "node", "right")
        first = _index_column(cols["first"], leaf, "nodes", "node", "first")
        count = _index_column(cols["count"], leaf, "nodes", "node", "count")
        a = np.where(leaf, first, left).astype(np.uint32)
        b = np.where(leaf, count, right).astype(np.uint32)
        rtri_col = _field(refs, "refs", "tri", "index")
        rtri = _index_column(rtri_col, np.ones(len(refs), dtype=bool), "refs", "reference", "tri")
        rlo = _field(refs, "refs", "min", "box")
        rhi = _field(refs, "refs", "max", "box")
        if params is None:
            params = {}
        if not isinstance(params, Mapping):
            raise ValueError(f"params: expected a dict, got {type(params).__name__}")
        try:
            pjson = json.dumps(dict(params), allow_nan=False)
        except (TypeError, ValueError) as e:
            raise ValueError(f"params: not JSON-serialisable: {e}") from None
        if not isinstance(builder, str):
            raise ValueError(f"builder: expected a string, got {builder!r}")
        mls = None if max_leaf_size is None else _uint("max_leaf_size", max_leaf_size)
        raw = _bvhq.Tree.from_arrays(
            scene._s, _boxes(lo, hi), leaf, a, b, np.ascontiguousarray(rtri), _boxes(rlo, rhi),
            builder, pjson, mls, bool(splits_references),
        )
        return cls._wrap(raw, scene)

    @property
    def nodes(self) -> np.ndarray:
        """The nodes as a read-only :data:`NODE_DTYPE` array (root at 0)."""
        if self._nodes is None:
            bounds, leaf, a, b = self._t.node_arrays()
            out = np.zeros(len(leaf), dtype=NODE_DTYPE)
            out["min"] = bounds[:, 0]
            out["max"] = bounds[:, 1]
            out["is_leaf"] = leaf
            out["left"] = np.where(leaf, 0, a)
            out["right"] = np.where(leaf, 0, b)
            out["first"] = np.where(leaf, a, 0)
            out["count"] = np.where(leaf, b, 0)
            self._nodes = _readonly(out)
        return self._nodes

    @property
    def refs(self) -> np.ndarray:
        """The references as a read-only :data:`REF_DTYPE` array."""
        if self._refs is None:
            tri, bounds = self._t.ref_arrays()
            out = np.zeros(len(tri), dtype=REF_DTYPE)
            out["tri"] = tri
            out["min"] = bounds[:, 0]
            out["max"] = bounds[:, 1]
            self._refs = _readonly(out)
        return self._refs

    @property
    def info(self) -> Dict[str, Any]:
        """What made the tree: ``builder``, ``params`` (every parameter, defaults included),
        ``scene_name``, ``scene_hash``, ``scene_triangles``, ``max_leaf_size``,
        ``splits_references``, ``kept_start_tree``."""
        return json.loads(self._t.info_json())

    def metrics(self, c_inn: float = C_INN, c_tri: float = C_TRI) -> Dict[str, Any]:
        """``bvhq_metrics::tree_metrics``: ``sah`` = ``sah_inner`` + ``sah_leaf``, ``epo`` =
        ``epo_inner`` + ``epo_leaf`` (Eq. 3, exact), ``eq2`` (Eq. 2), ``cost`` and ``stats``
        (nodes, leaves, references, leaf sizes, depths): the ``metrics`` object that
        ``bvhq metrics --json`` prints, value for value."""
        return json.loads(self._t.metrics_json(float(c_inn), float(c_tri)))

    def validate(self) -> None:
        """Checks every invariant against the scene again; ``ValueError`` names the first
        broken one and its node or reference."""
        self._t.validate()

    def save(self, path: PathLike) -> None:
        """Writes the ``.bvhq`` file (the CLI's format, written atomically). The scene source
        is recorded when the CLI can reopen it (a zoo spec or a scene file); otherwise pass
        ``--scene`` to the CLI."""
        self._t.save(_path(path, "path"))

    def trace(
        self,
        rays: "Rays",
        kernel: str = "scalar",
        counters: bool = True,
        width: int = 32,
        variant: str = "while_while",
        isa: Optional[str] = None,
        reps: int = 5,
        warmup: int = 1,
        pin: bool = True,
    ) -> TraceResult:
        """Traces ``rays`` (closest hit for primary/diffuse, any hit for shadow/AO rays).

        ``kernel``: ``"scalar"`` (single ray) or ``"simd"`` (``width`` 8, 16 or 32 rays in
        lockstep, ``variant`` ``while_while`` or ``speculative``, ``isa`` ``portable`` /
        ``avx2`` / ``avx512``, default the best this CPU runs). Both kernels give the same
        closest hits (and the same occluded rays for any-hit queries). ``counters``: per-ray inner / leaf / triangle counts and the LCV. Timing:
        ``warmup`` untimed runs, then ``reps`` timed runs without counters
        (``bvhq_trace::measure_interleaved``, thread pinned when ``pin``); ``ns_per_ray`` is
        their median, and ``reps=0`` skips timing.
        """
        if not isinstance(rays, Rays):
            raise ValueError(f"rays: expected a bvhq.Rays, got {type(rays).__name__}")
        if not isinstance(kernel, str) or not isinstance(variant, str):
            raise ValueError("kernel and variant must be strings")
        if isa is not None and not isinstance(isa, str):
            raise ValueError(f"isa: expected a string or None, got {isa!r}")
        w = _uint("width", width, 16)
        r = _uint("reps", reps, 32)
        wu = _uint("warmup", warmup, 32)
        tri, t, ctr, lcv, timing, stats, name = self._t.trace(
            rays._r, kernel, bool(counters), w, variant, isa, r, wu, bool(pin)
        )
        return TraceResult(
            Hits(tri, t),
            None if ctr is None else Counters(*ctr),
            lcv,
            None if timing is None else json.loads(timing),
            None if stats is None else json.loads(stats),
            name,
        )

    def __repr__(self) -> str:
        """A short description for the REPL."""
        info = self.info
        return f"Tree({info['builder']!r} on {info['scene_name']!r}, {len(self.nodes)} nodes, {len(self.refs)} refs)"


def load_tree(path: PathLike, scene: Scene) -> Tree:
    """Reads a ``.bvhq`` file (as ``bvhq build`` or :meth:`Tree.save` writes it) and checks it
    against ``scene``: the scene it was built for (by content hash) and every invariant.
    ``OSError`` when the file cannot be read, ``ValueError`` when it is malformed or invalid."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a bvhq.Scene, got {type(scene).__name__}")
    return Tree._wrap(_bvhq.load_tree(_path(path, "path"), scene._s), scene)


# ---------------------------------------------------------------------------------------------
# Rays


class Rays:
    """A ray set: ``org`` and ``dir`` float32 (N, 3), ``t_min`` and ``t_max`` float32 (N,)
    (read-only), with its ``header`` (scene, kind, query, every parameter, the cameras) and
    ``params``. Made by :func:`rays` or :func:`load_rays`."""

    __slots__ = ("_r", "_arrays")

    def __init__(self) -> None:
        """Not for direct use: see the class documentation."""
        raise TypeError("make Rays with bvhq.rays or bvhq.load_rays")

    @classmethod
    def _wrap(cls, raw: Any) -> "Rays":
        """Wraps an object of the compiled module (no copy)."""
        r = cls.__new__(cls)
        r._r = raw
        r._arrays = None
        return r

    def _get(self, i: int) -> np.ndarray:
        """The ``i``-th of (org, dir, t_min, t_max), fetched once."""
        if self._arrays is None:
            self._arrays = tuple(_readonly(a) for a in self._r.arrays())
        return self._arrays[i]

    @property
    def org(self) -> np.ndarray:
        """Ray origins, float32 (N, 3)."""
        return self._get(0)

    @property
    def dir(self) -> np.ndarray:
        """Ray directions (unit length), float32 (N, 3)."""
        return self._get(1)

    @property
    def t_min(self) -> np.ndarray:
        """Start of each ray's interval, float32 (N,)."""
        return self._get(2)

    @property
    def t_max(self) -> np.ndarray:
        """End of each ray's interval (inf for primary and diffuse rays), float32 (N,)."""
        return self._get(3)

    @property
    def header(self) -> Dict[str, Any]:
        """The file header: scene_name, scene_hash, kind, query, params, light, ao_length,
        viewpoints, primary_hits, rays."""
        return json.loads(self._r.header_json())

    @property
    def params(self) -> Dict[str, Any]:
        """Every parameter that made the rays (``RayParams``)."""
        return self.header["params"]

    @property
    def kind(self) -> str:
        """``primary``, ``diffuse``, ``shadow`` or ``ao``."""
        return self.header["kind"]

    @property
    def query(self) -> str:
        """``closest`` (primary, diffuse) or ``any`` (shadow, AO)."""
        return self.header["query"]

    def save(self, path: PathLike) -> None:
        """Writes the ``.rays`` file (the CLI's format), atomically."""
        self._r.save(_path(path, "path"))

    def __len__(self) -> int:
        """Number of rays."""
        return len(self._r)

    def __repr__(self) -> str:
        """A short description for the REPL."""
        h = self.header
        return f"Rays({h['kind']}, {h['rays']} rays, scene {h['scene_name']!r})"


def rays(
    scene: Scene,
    kind: str = "diffuse",
    res: Tuple[int, int] = (256, 192),
    spp: int = 8,
    seed: int = 1,
    viewpoints: Optional[Sequence[str]] = None,
    ao_length: float = 0.1,
    light: Optional[Sequence[float]] = None,
    pull_back: Optional[float] = None,
    tree: Optional[Tree] = None,
    builder: str = "sweep_sah",
    max_rays: int = 100_000_000,
) -> Rays:
    """Generates rays from the scene's viewpoints (``bvhq_trace::RaySet::generate``), as
    ``bvhq rays`` does, with the same defaults.

    ``kind``: ``primary`` (one per pixel), ``diffuse`` (``spp`` cosine-weighted bounces per
    pixel hit), ``shadow`` (one per pixel hit, towards ``light``, default above the scene),
    ``ao`` (``spp`` per pixel hit, ``ao_length`` × the scene diagonal long). ``res``:
    (width, height) per viewpoint; ``viewpoints``: names (default all); ``seed``: the
    sampling seed; ``pull_back``: None offsets secondary origins along the normal, a number
    pulls them back along the primary ray by that fraction of the diagonal. ``tree`` (or a
    tree built with ``builder``) finds the primary hits; every valid tree gives the same rays.
    ``max_rays`` refuses (``ValueError``) a request for more rays than that (32 bytes each)
    before any is made.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a bvhq.Scene, got {type(scene).__name__}")
    if not isinstance(kind, str):
        raise ValueError(f"kind: expected a string, got {kind!r}")
    try:
        w, h = res
    except (TypeError, ValueError):
        raise ValueError(f"res {res!r}: expected (width, height)") from None
    w, h = _uint("res width", w), _uint("res height", h)
    spp = _uint("spp", spp)
    seed = _uint("seed", seed, 64)
    if viewpoints is None:
        views: List[str] = []
    elif isinstance(viewpoints, str):
        views = [viewpoints]
    else:
        views = [str(v) for v in viewpoints]
    n_views = len(views) if views else len(scene.viewpoints)
    per_pixel = spp if kind in ("diffuse", "ao") else 1
    most = n_views * w * h * per_pixel
    if most > _uint("max_rays", max_rays, 63):
        raise ValueError(
            f"{n_views} viewpoints x {w}x{h} pixels x {per_pixel} rays per pixel = {most} rays is more than "
            f"max_rays={max_rays}"
        )
    lt = None
    if light is not None:
        lt = [float(x) for x in light]
        if len(lt) != 3:
            raise ValueError(f"light {light!r}: expected (x, y, z)")
    pb = None if pull_back is None else float(pull_back)
    if tree is not None and not isinstance(tree, Tree):
        raise ValueError(f"tree: expected a bvhq.Tree, got {type(tree).__name__}")
    raw = _bvhq.Rays.generate(
        scene._s, kind, w, h, spp, seed, views, float(ao_length), lt, pb,
        None if tree is None else tree._t, str(builder),
    )
    return Rays._wrap(raw)


def load_rays(path: PathLike) -> Rays:
    """Reads a ``.rays`` file (as ``bvhq rays`` or :meth:`Rays.save` writes it). ``OSError``
    when it cannot be read, ``ValueError`` when it is malformed."""
    return Rays._wrap(_bvhq.Rays.load(_path(path, "path")))


# ---------------------------------------------------------------------------------------------
# The study

_TREE_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def _study_scene(s: Any) -> str:
    """A study scene as the spec the runner opens: a zoo spec or a file path; a :class:`Scene`
    by its source when the CLI can reopen it (a zoo spec or an existing file)."""
    if isinstance(s, Scene):
        src = s.source
        if src.startswith("zoo:") or os.path.isfile(src):
            return src
        raise ValueError(
            f"scenes: {s!r} was made from arrays ({src}); the study opens scenes by file or zoo spec, "
            "so write it to a file first"
        )
    return _path(s, "scenes")


def _study_trees(trees: Any, folder: str) -> List[str]:
    """The tree files for the study: paths as given (a folder: its ``.bvhq`` files), and
    :class:`Tree` objects (or renamed files) saved into ``folder`` as ``NAME.bvhq``, NAME being
    the mapping key, else the tree's builder (``_2``, ``_3``, ... when repeated)."""
    if trees is None:
        return []
    if isinstance(trees, (str, os.PathLike)):
        p = os.fspath(trees)
        if os.path.isdir(p):
            files = sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".bvhq"))
            if not files:
                raise ValueError(f"trees: {p}: the folder holds no .bvhq tree file")
            return files
        return [p]
    if isinstance(trees, Tree):
        items: List[Tuple[Optional[str], Any]] = [(None, trees)]
    elif isinstance(trees, Mapping):
        items = [(k, v) for k, v in trees.items()]
    elif isinstance(trees, (list, tuple)):
        items = [(None, v) for v in trees]
    else:
        raise ValueError(f"trees: expected a Tree, a path, or a list or dict of them, got {type(trees).__name__}")
    files: List[str] = []
    used: Dict[str, int] = {}
    for key, t in items:
        if key is not None and (not isinstance(key, str) or not _TREE_NAME.match(key)):
            raise ValueError(f"trees: name {key!r}: use letters, digits, '_', '-' and '.' (it names the file and the rows)")
        if isinstance(t, Tree):
            name = key if key is not None else re.sub(r"[^A-Za-z0-9_.-]", "_", t.info["builder"]) or "tree"
        elif isinstance(t, (str, os.PathLike)):
            if key is None:
                files.append(os.fspath(t))
                continue
            name = key
        else:
            raise ValueError(f"trees: expected a bvhq.Tree or a path, got {type(t).__name__}")
        used[name] = used.get(name, 0) + 1
        if used[name] > 1:
            if key is not None:
                raise ValueError(f"trees: name {key!r} given twice")
            name = f"{name}_{used[name]}"
        path = os.path.join(folder, f"{name}.bvhq")
        if isinstance(t, Tree):
            t.save(path)
        else:
            with open(os.fspath(t), "rb") as src, open(path, "wb") as dst:
                dst.write(src.read())
        files.append(path)
    return files


#: :func:`builders` under another name, for :func:`study`, whose ``builders`` argument hides it.
_registered_builders = builders


def study(
    scenes: Union[PathLike, Scene, Sequence[Union[PathLike, Scene]]],
    builders: Optional[Sequence[str]] = None,
    trees: Union[None, PathLike, Tree, Sequence[Union[Tree, PathLike]], Mapping[str, Union[Tree, PathLike]]] = None,
    kernels: Union[str, Sequence[str]] = ("scalar",),
    res: Tuple[int, int] = (64, 48),
    spp: int = 4,
    reps: int = 3,
    seed: int = 1,
    out: Optional[PathLike] = None,
    **options: Any,
) -> Any:
    """Runs the study of ``bvhq study`` in-process (``bvhq_study::runner``, the CLI's code)
    and returns its result rows.

    - ``scenes``: zoo specs (``"zoo:city:10000:1"``), scene files, or :class:`Scene` objects
      that came from either.
    - ``builders``: registered builder names (default: all of them, as the CLI).
    - ``trees``: trees made elsewhere, measured beside the builders on the scene each was
      built for (found by its content hash among ``scenes``; a tree of another scene raises
      ``ValueError``): a :class:`Tree`, a ``.bvhq`` path, a folder of ``.bvhq`` files, or a
      list of them, or a dict ``{name: Tree or path}``. Their rows' ``builder`` is
      ``file:NAME`` (NAME: the dict key, the file's stem, or the tree's builder), their
      ``builder_params`` the tree's recorded builder and parameters and the file's content
      hash. They are never rotated (a tree cannot be rebuilt for the rotated scene).
    - ``kernels``: any of ``scalar``, ``simd``, ``throughput``.
    - ``res``, ``spp``, ``seed``: the diffuse rays (``res`` per viewpoint, ``spp`` bounces per
      pixel); ``reps``: timed repetitions per cell (median reported), after one warm-up round.
    - ``out``: the study folder (cells, trees, rays, ``config.json``; ``bvhq report OUT``
      writes the report). A re-run into the same folder measures only missing cells. Default:
      a temporary folder, removed afterwards.
    - ``options``: further fields of the study's configuration by name: ``rotated`` (False:
      the §4.4 rotated scenes), ``rotated_kernels``, ``rotated_ray_stride``, ``layout_test``
      (False: the §6 node-layout test), ``layout_seed``, ``image_width`` / ``image_height``
      (0: no Figure 2 images), ``viewpoints``, ``simd_width`` (32), ``ray_builder``,
      ``shard`` (``(K, N)``), ``warmup`` (1), ``pin``, ``target_ci``, ``max_reps``, ``c_inn``,
      ``c_tri``, ``ray_kind``, ``light``, ``ao_fraction``, ``widths`` (e.g. ``[2, 4, 8]``: each
      builder's tree also collapsed to 4 and 8 children and traced by the wide kernel, rows
      of kernel ``wide4`` / ``wide8``), ``wide_collapse`` (``"dp"`` or ``"greedy"``). An unknown option raises
      ``ValueError`` listing them.

    Returns a pandas ``DataFrame`` (one row per scene x builder x rotation x layout x kernel,
    the columns of ``results.csv``, in order) when pandas can be imported, otherwise a list of
    dicts with the same keys. pandas is optional, never required. Bad input raises
    ``ValueError`` before anything is measured.
    """
    if isinstance(scenes, (str, os.PathLike, Scene)):
        scenes = [scenes]
    specs = [_study_scene(s) for s in scenes]
    if builders is None:
        names = [b["name"] for b in _registered_builders()]
    elif isinstance(builders, str):
        names = [builders]
    else:
        names = [str(b) for b in builders]
    ks = [kernels] if isinstance(kernels, str) else [str(k) for k in kernels]
    try:
        w, h = res
    except (TypeError, ValueError):
        raise ValueError(f"res {res!r}: expected (width, height)") from None
    w, h = _uint("res width", w), _uint("res height", h)
    spp_, reps_, seed_ = _uint("spp", spp), _uint("reps", reps), _uint("seed", seed, 64)
    try:
        opts = json.dumps(options, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"options: not JSON-serialisable: {e}") from None
    with tempfile.TemporaryDirectory(prefix="bvhq-study-") as tmp:
        tree_dir = os.path.join(tmp, "trees")
        os.mkdir(tree_dir)
        files = _study_trees(trees, tree_dir)
        folder = os.path.join(tmp, "out") if out is None else _path(out, "out")
        rows = json.loads(_bvhq.study(specs, names, ks, w, h, spp_, reps_, seed_, folder, opts, files))
    try:
        import pandas  # type: ignore[import-not-found]
    except ImportError:
        return rows
    return pandas.DataFrame(rows, columns=list(rows[0]) if rows else None)

