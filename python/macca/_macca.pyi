"""Type stubs of the native module (crates/macca-py). Use the Python API
(`macca`, `macca.causal`, `macca.pettingzoo`); these are its building blocks."""

from os import PathLike
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
LIBTORCH_VERSION: str
ARRAYS: List[str]

_Path = Union[str, PathLike[str]]
F32 = npt.NDArray[np.float32]
Bools = npt.NDArray[np.bool_]

def env_names() -> List[str]: ...
def set_threads(threads: int) -> None: ...

class VecEnv:
    def __init__(
        self, name: str, num_envs: int = 1, seed: int = 0, threads: int = 1, prey: str = "frozen", auto_reset: bool = True
    ) -> None: ...
    @property
    def spec_json(self) -> str: ...
    @property
    def prey_policy(self) -> Optional[str]: ...
    def reset(self, seed: Optional[int] = None) -> F32: ...
    def step(self, actions: F32) -> Tuple[F32, F32, F32, Bools, Bools, Dict[str, Any]]: ...
    def obs(self) -> F32: ...
    def state(self) -> F32: ...
    def avail_actions(self) -> Optional[Bools]: ...

def load_dataset(dir: _Path) -> Dict[str, Any]: ...
def save_dataset(dir: _Path, arrays: Dict[str, np.ndarray], card: str, overwrite: bool = False) -> str: ...
def validate_dataset(arrays: Dict[str, np.ndarray], card: str) -> str: ...
def collect(
    env: str,
    tier: str,
    transitions: int,
    seed: int = 0,
    noise: float = 0.1,
    threads: int = 2,
    policies: Optional[_Path] = None,
    out: Optional[_Path] = None,
    overwrite: bool = False,
    progress: Optional[Callable[[int, int], None]] = None,
    episodes: Optional[int] = None,
    accept_drift: bool = False,
) -> Dict[str, Any]: ...

class CausalModel:
    @property
    def run_dir(self) -> str: ...
    @property
    def dims(self) -> Tuple[int, int, int]: ...
    @property
    def origin(self) -> Tuple[str, str]: ...
    @property
    def config_json(self) -> str: ...
    def assign(self, state: F32, actions: F32) -> F32: ...
    def assign_dataset(self, arrays: Dict[str, np.ndarray], card: str) -> F32: ...
    def masks_json(self) -> str: ...

def fit(
    out: _Path,
    dataset: Optional[_Path] = None,
    arrays: Optional[Dict[str, np.ndarray]] = None,
    card: Optional[str] = None,
    config: Optional[_Path] = None,
    sets: List[str] = ...,
    overwrite: bool = False,
    threads: int = 1,
    progress: Optional[Callable[[int, int, float, float, float], None]] = None,
) -> Tuple[CausalModel, str]: ...
def load(run: _Path) -> CausalModel: ...
def feature_names(card: str) -> Tuple[List[str], List[str]]: ...
def train(
    algo: str,
    dataset: _Path,
    out: _Path,
    reward: str = "team",
    seed: int = 0,
    causal: Optional[_Path] = None,
    config: Optional[_Path] = None,
    sets: List[str] = ...,
    threads: int = 1,
    fresh: bool = False,
    stop_after: Optional[int] = None,
    progress: Optional[Callable[[int, int, float, Optional[float]], None]] = None,
) -> Tuple[str, bool]: ...
