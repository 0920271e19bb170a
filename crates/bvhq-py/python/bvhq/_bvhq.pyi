# Types of the compiled module; the public API, with its documentation, is bvhq/__init__.py.
from typing import List, Optional, Sequence, Tuple

import numpy as np

C_INN: float
C_TRI: float

class Scene:
    def __init__(self, vertices: np.ndarray, indices: np.ndarray, name: str = ..., source: str = ...) -> None: ...
    name: str
    source: str
    hash: str
    triangle_count: int
    vertex_count: int
    def vertices(self) -> np.ndarray: ...
    def indices(self) -> np.ndarray: ...
    def info_json(self) -> str: ...
    def viewpoints_json(self) -> str: ...

class Tree:
    @staticmethod
    def from_arrays(
        scene: Scene,
        node_bounds: np.ndarray,
        is_leaf: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        ref_tri: np.ndarray,
        ref_bounds: np.ndarray,
        builder: str,
        params_json: str,
        max_leaf_size: Optional[int] = ...,
        splits_references: bool = ...,
    ) -> "Tree": ...
    def node_arrays(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
    def ref_arrays(self) -> Tuple[np.ndarray, np.ndarray]: ...
    def info_json(self) -> str: ...
    def scene(self) -> Scene: ...
    def metrics_json(self, c_inn: float, c_tri: float) -> str: ...
    def validate(self) -> None: ...
    def save(self, path: str) -> None: ...
    def trace(
        self,
        rays: "Rays",
        kernel: str,
        counters: bool,
        width: int,
        variant: str,
        isa: Optional[str],
        reps: int,
        warmup: int,
        pin: bool,
    ) -> Tuple[
        np.ndarray,
        np.ndarray,
        Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]],
        Optional[float],
        Optional[str],
        Optional[str],
        str,
    ]: ...

class Rays:
    @staticmethod
    def generate(
        scene: Scene,
        kind: str,
        width: int,
        height: int,
        spp: int,
        seed: int,
        viewpoints: List[str],
        ao_fraction: float,
        light: Optional[Sequence[float]],
        pull_back: Optional[float],
        tree: Optional[Tree],
        builder: str,
    ) -> "Rays": ...
    @staticmethod
    def load(path: str) -> "Rays": ...
    def save(self, path: str) -> None: ...
    def arrays(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
    def header_json(self) -> str: ...
    def __len__(self) -> int: ...

def load_scene(path: str) -> Scene: ...
def open_scene(spec: str) -> Scene: ...
def zoo_kinds_json() -> str: ...
def builders_json() -> str: ...
def build(scene: Scene, builder: str, params: List[Tuple[str, str]], collapse: Optional[str] = ...) -> Tree: ...
def load_tree(path: str, scene: Scene) -> Tree: ...
def study(
    scenes: List[str],
    builders: List[str],
    kernels: List[str],
    width: int,
    height: int,
    spp: int,
    reps: int,
    seed: int,
    out: str,
    options_json: str,
    trees: List[str],
) -> str: ...
