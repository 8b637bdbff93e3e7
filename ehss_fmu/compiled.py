"""Loading a compiled kernel beside its pure-Python twin (the plant's, the controller's).

``ehss build`` compiles each kernel with ``-DEHSS_KERNEL_HASH`` set to the SHA-256 of its
C sources. :func:`load_kernel` trusts a library only if that hash matches the sources
beside it (where they are shipped: not in an FMU) and the library's table sizes match the
Python side's; otherwise the caller runs its pure-Python path. ``EHSS_PURE_PYTHON=1``
switches every kernel off (:data:`PURE_PYTHON`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

#: ``EHSS_PURE_PYTHON=1`` (or true/yes): no compiled kernel is used.
PURE_PYTHON = os.environ.get("EHSS_PURE_PYTHON", "") in ("1", "true", "yes")


def source_hash(sources: Iterable[Path]) -> str | None:
    """SHA-256 of the C sources (None where they are not shipped, as in an FMU)."""
    sources = tuple(sources)
    if not all(path.exists() for path in sources):
        return None
    digest = hashlib.sha256()
    for path in sources:
        digest.update(path.read_bytes())
    return digest.hexdigest()


def load_kernel(
    library: Path, sources: Iterable[Path], prefix: str, counts: dict[str, int]
) -> ctypes.CDLL | None:
    """The library ``library`` if it loads and is the build of ``sources``, else None.

    Parameters
    ----------
    library : Path
        The shared library.
    sources : iterable of Path
        Its C sources (their hash is compiled in as ``<prefix>_kernel_hash()``).
    prefix : str
        Prefix of the library's symbols (``ehss_plant``, ``ehss_ctrl``).
    counts : dict
        ``<prefix>_<name>()`` -> the length the Python side expects (table sizes).
    """
    if not library.exists():
        return None
    try:
        lib = ctypes.CDLL(str(library))
    except OSError:
        return None
    hash_of = getattr(lib, f"{prefix}_kernel_hash")
    hash_of.restype = ctypes.c_char_p
    expected = source_hash(sources)
    if any(getattr(lib, f"{prefix}_{name}")() != n for name, n in counts.items()) or (
        expected is not None and hash_of().decode() != expected
    ):
        return None  # built from other sources: stale, never trusted
    return lib


class Switch:
    """A compiled part's on/off switch: on unless ``EHSS_PURE_PYTHON``, and in effect only
    where ``load()`` finds the library. A module publishes its three methods as
    ``available``, ``enabled`` and ``set_enabled``."""

    def __init__(self, load: Callable[[], Any]):
        self._load = load
        self._on = not PURE_PYTHON

    def available(self) -> bool:
        """True if the library is built and loads."""
        return self._load() is not None

    def enabled(self) -> bool:
        """True if the compiled part is switched on and available."""
        return self._on and self.available()

    def set_enabled(self, on: bool) -> None:
        """Switch the compiled part on (where available) or off."""
        self._on = bool(on)
