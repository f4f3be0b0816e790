"""The owner of numba's on-disk cache of the planning kernels.

numba caches each compiled kernel beside its source file (``__pycache__``, or under
NUMBA_CACHE_DIR) and invalidates an entry when that file changes, but not when a kernel it calls
in another file changes. The kernels here call across files (KOMO's evaluation calls the forward
kinematics), so the rule is: one stamp, the hash of every kernel source file together; when it
differs from the stamp stored in the cache, every cached kernel of these files is dropped.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path

ROOT = Path(__file__).parent
KERNEL_FILES = ("kin/kernels.py", "geom/narrowphase.py", "komo/kernels.py", "komo/compiled_solver.py", "optim/kernels.py",
                "motion/kernels.py", "buffers.py")


def _probe():  # a function for numba's cache locators
    pass


def cache_dir(source: Path) -> Path:
    """Where numba caches the kernels of ``source``: NUMBA_CACHE_DIR, else the file's __pycache__
    where it is writable, else the user-wide cache (~/.cache/numba/...); numba's own choice."""
    from numba.core.caching import CacheImpl

    for locator in CacheImpl._locator_classes:
        found = locator.from_function(_probe, str(source))
        if found is not None:
            return Path(found.get_cache_path())
    return source.parent / "__pycache__"


def kernel_cache_dir() -> Path:
    """The cache directory of the kinematics kernels (where the stamp lives)."""
    return _dirs(ROOT, KERNEL_FILES)[0]


def _dirs(root: Path, files: tuple[str, ...]) -> list[Path]:
    out = []
    for rel in files:
        try:
            out.append(cache_dir(root / rel))
        except Exception:  # numba's locators are internal: never fail an import on them
            out.append(Path(os.environ.get("NUMBA_CACHE_DIR") or (root / rel).parent / "__pycache__"))
    return out


def check(root: Path = ROOT, files: tuple[str, ...] = KERNEL_FILES) -> bool:
    """Drop every cached kernel of ``files`` (paths below ``root``) when any of them changed since
    the cache was stamped; warn that the first use compiles. Returns whether it dropped them."""
    digest = hashlib.sha256(b"".join((root / rel).read_bytes() for rel in files)).hexdigest()
    dirs = _dirs(root, files)
    stamp = dirs[0] / "planners-kernels.stamp"
    try:
        if stamp.is_file() and stamp.read_text() == digest:
            return False
        for rel, d in zip(files, dirs):
            for f in d.glob(f"{Path(rel).stem}.*.nb[ic]"):
                f.unlink(missing_ok=True)
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba falls back to its user-wide cache by itself
        return False
    warnings.warn(f"planners: numba compiles the planning kernels on first use (one to two minutes on 2 cores); "
                  f"they are cached in {dirs[0]} and beside it for later runs", stacklevel=3)
    return True
