"""Loads the native module, and with it libtorch.

The extension (``macca/_macca.*.so``) is linked against the libtorch that
``scripts/setup-libtorch.sh`` installed: its run path is the checkout's
``.libtorch/lib``, a link into ``~/.cache/macca/libtorch-2.11.0``, so a
fresh machine that ran the README's set-up imports it with no environment
variable. ``MACCA_LIBTORCH=/path/to/libtorch`` (a directory with ``lib/``)
loads that libtorch instead: its libraries are loaded first, by name, and the
extension then uses them.
"""

from __future__ import annotations

import ctypes
import os

_LIBS = ("libc10.so", "libtorch_cpu.so")


def _preload(root: str) -> None:
    lib = os.path.join(root, "lib")
    for name in _LIBS:
        path = os.path.join(lib, name)
        if not os.path.isfile(path):
            raise ImportError(
                f"MACCA_LIBTORCH={root}: {path} not found (expected a libtorch {'2.11.0'} directory with lib/{name})"
            )
        ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)


def _cached() -> str:
    cache = os.environ.get("MACCA_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "macca")
    return os.path.join(cache, "libtorch-2.11.0")


_root = os.environ.get("MACCA_LIBTORCH")
if _root:
    _preload(_root)

try:
    from . import _macca  # noqa: E402
except ImportError as e:  # pragma: no cover - the message is the point
    if ("libtorch" in str(e) or "libc10" in str(e)) and not _root and os.path.isdir(_cached()):
        # The run path is gone (the checkout moved): the set-up script's cache.
        _preload(_cached())
        from . import _macca  # noqa: E402
    elif "libtorch" in str(e) or "libc10" in str(e):
        raise ImportError(
            f"macca: the native module cannot load libtorch ({e}). Run scripts/setup-libtorch.sh in the macca "
            "checkout the package was built from (it installs libtorch 2.11.0 into ~/.cache/macca and links "
            ".libtorch to it), or set MACCA_LIBTORCH to a libtorch 2.11.0 directory."
        ) from e
    raise

__all__ = ["_macca"]
