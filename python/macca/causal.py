"""The MACCA causal model: fit it on a team-reward dataset, get each agent's
individual reward back, and look at the masks (which state and action
dimensions cause each agent's reward).

    model = macca.causal.fit(dataset, out="runs/my-fit")      # or a dataset directory
    r = model.assign(state, actions)                           # [T, N]
    m = model.masks()                                          # soft and binary masks, with names
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable, Dict, Optional, Tuple, Union

import numpy as np

from ._native import _macca

__all__ = ["CausalModel", "Masks", "fit", "load"]


@dataclasses.dataclass(frozen=True)
class Masks:
    """Per-agent masks: mean soft masks over the dataset and their binarisation
    at ``threshold`` (``h``), with the feature names of the joint state and
    joint action."""

    state_soft: np.ndarray  #: float64 [N, D_s]
    state_binary: np.ndarray  #: bool [N, D_s]
    action_soft: np.ndarray  #: float64 [N, D_a]
    action_binary: np.ndarray  #: bool [N, D_a]
    state_features: Tuple[str, ...]
    action_features: Tuple[str, ...]
    threshold: float
    rho_sr: float
    rho_ar: float
    team_mse: float
    individual_mse: Optional[Tuple[float, ...]]
    report: Dict[str, Any]  #: the whole masks.json

    def parents(self, agent: int) -> Tuple[Tuple[str, ...], Tuple[str, ...]]:
        """The state and action features kept for ``agent``'s reward."""
        s = tuple(f for f, b in zip(self.state_features, self.state_binary[agent]) if b)
        a = tuple(f for f, b in zip(self.action_features, self.action_binary[agent]) if b)
        return s, a


class CausalModel:
    """A fitted model (``fit`` or ``load``)."""

    def __init__(self, native: Any) -> None:
        self._m = native

    @property
    def run_dir(self) -> str:
        return os.fspath(self._m.run_dir)

    @property
    def n_agents(self) -> int:
        return self._m.dims[0]

    @property
    def state_dim(self) -> int:
        return self._m.dims[1]

    @property
    def action_dim(self) -> int:
        """The joint action's size ``D_a`` (N times each agent's)."""
        return self._m.dims[2]

    @property
    def config(self) -> Dict[str, Any]:
        return json.loads(self._m.config_json)

    def assign(self, state: Any, actions: Any) -> np.ndarray:
        """Individual rewards ``[T, N]`` of joint states ``[T, D_s]`` and actions
        ``[T, N, A]`` (or joint actions ``[T, D_a]``)."""
        s = _array(state, "state")
        a = _array(actions, "actions")
        if a.ndim == 3:
            a = a.reshape(a.shape[0], -1)
        return self._m.assign(s, a)

    def assign_dataset(self, dataset: Any) -> np.ndarray:
        """Individual rewards ``[T, N]`` of every transition of a dataset of the
        task the model was fitted on (what ``macca causal assign`` writes)."""
        from . import Dataset, load_dataset

        ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset)
        return self._m.assign_dataset(ds._arrays(), json.dumps(ds.card))

    def masks(self) -> Masks:
        r = json.loads(self._m.masks_json())
        sr, ar = r["state_to_reward"], r["action_to_reward"]
        ind = r.get("individual_mse")
        return Masks(
            state_soft=np.asarray(sr["soft"], dtype=np.float64),
            state_binary=np.asarray(sr["binary"], dtype=bool),
            action_soft=np.asarray(ar["soft"], dtype=np.float64),
            action_binary=np.asarray(ar["binary"], dtype=bool),
            state_features=tuple(r["state_features"]),
            action_features=tuple(r["action_features"]),
            threshold=float(r["threshold"]),
            rho_sr=float(r["rho_sr"]),
            rho_ar=float(r["rho_ar"]),
            team_mse=float(r["team_mse"]),
            individual_mse=None if ind is None else tuple(ind),
            report=r,
        )

    def __repr__(self) -> str:
        return repr(self._m)


def _array(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "fiub":
        raise TypeError(f"{name}: expected a numeric array, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float32)


def _sets(options: Dict[str, Any]) -> list:
    from . import _sets as sets

    return sets(options)


def _count(x: Any, name: str) -> Any:
    from . import _count as count

    return count(x, name)


def fit(
    dataset: Any,
    out: Union[str, "os.PathLike[str]"],
    overwrite: bool = False,
    threads: int = 1,
    config: Optional[Union[str, "os.PathLike[str]"]] = None,
    progress: Union[bool, Callable[[int, int, float, float, float], None]] = True,
    **options: Any,
) -> CausalModel:
    """Fits the causal model on ``dataset`` (a ``macca.Dataset``, e.g. from
    ``Dataset.from_arrays``, or a dataset directory) in run directory ``out``,
    as ``macca causal fit`` does (same defaults, same files). Keyword options
    are its ``--set key=value`` (``steps=2000``, ``lambda1=0.01``, ...).

    An unfinished fit in ``out`` resumes. Ctrl-C (KeyboardInterrupt) stops the
    fit at once with a checkpoint in ``out``; calling ``fit`` again with the same
    arguments resumes it to the numbers the uninterrupted fit gives.
    ``progress``: True for a tqdm bar (plain lines without tqdm), False for
    none, or a callable ``(step, total, loss, reward_loss, sparsity)``."""
    from . import Dataset
    from ._progress import fit_bar

    cb = fit_bar() if progress is True else (progress or None)
    kw: Dict[str, Any] = dict(
        out=os.fspath(out),
        config=None if config is None else os.fspath(config),
        sets=_sets(options),
        overwrite=bool(overwrite),
        threads=_count(threads, "threads"),
        progress=cb,
    )
    if isinstance(dataset, Dataset):
        model, _masks = _macca.fit(arrays=dataset._arrays(), card=json.dumps(dataset.card), **kw)
    else:
        model, _masks = _macca.fit(dataset=os.fspath(dataset), **kw)
    return CausalModel(model)


def load(run_dir: Union[str, "os.PathLike[str]"]) -> CausalModel:
    """The model fitted in ``run_dir`` (by ``macca causal fit`` or ``fit``)."""
    return CausalModel(_macca.load(os.fspath(run_dir)))
