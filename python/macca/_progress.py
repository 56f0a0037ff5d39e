"""Progress reports: a tqdm bar when tqdm is installed, else plain lines."""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, Optional

try:  # optional
    from tqdm.auto import tqdm as _tqdm
except Exception:  # pragma: no cover - depends on the environment
    _tqdm = None


class _Bar:
    """Called with ``(done, total, *figures)``; shows a bar or prints a line every
    5 seconds and at the end."""

    def __init__(self, desc: str, unit: str, fmt: Optional[Callable[..., str]] = None) -> None:
        self.desc, self.unit, self.fmt = desc, unit, fmt
        self.bar: Any = None
        self.last = 0.0

    def __call__(self, done: int, total: int, *figures: Any) -> None:
        msg = self.fmt(*figures) if self.fmt else ""
        if _tqdm is not None:
            if self.bar is None:
                self.bar = _tqdm(total=total, desc=self.desc, unit=self.unit, leave=False)
            self.bar.total = total
            self.bar.n = done
            if msg:
                self.bar.set_postfix_str(msg, refresh=False)
            self.bar.refresh()
            if done >= total:
                self.bar.close()
            return
        now = time.monotonic()
        if now - self.last >= 5.0 or done >= total:
            self.last = now
            print(f"{self.desc}: {done}/{total} {self.unit} {msg}".rstrip(), file=sys.stderr, flush=True)


def counter(desc: str, unit: str) -> _Bar:
    return _Bar(desc, unit)


def fit_bar() -> _Bar:
    return _Bar("causal fit", "steps", lambda loss, mse, reg: f"loss {loss:.5f} (reward {mse:.5f}, sparsity {reg:.5f})")


def train_lines() -> _Bar:
    return _Bar(
        "train",
        "rounds",
        lambda ret, score: f"return {ret:.1f}" + ("" if score is None else f" score {score:.1f}"),
    )
