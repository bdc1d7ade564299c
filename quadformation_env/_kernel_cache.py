"""Keep numba's on-disk cache of the kernels consistent with the package's sources.

numba keys a cached kernel on its own source file only. The kernels call one another across
modules (``envs.fused.advance`` compiles in ``control.expert``, ``dynamics.rigid_body``, ...),
so after an edit or a ``git pull`` that changes only a callee, the caller's cache would
still hold the old callee (or a module constant it froze in). At import, this module hashes
the source files of the simulation layers and, when the hash differs from the one recorded
beside the cache, deletes the package's cached kernels (``__pycache__/*.nbi, *.nbc``) so
they are compiled afresh. It costs about a millisecond; a read-only installation is left
alone. The modules of :data:`ABOVE_KERNELS` (the training and evaluation harness and the
SB3 adapter) are left out of the hash: no kernel and no module a kernel imports imports
them (``tests/test_layers.py`` checks it), so editing them keeps the cache.

The first run after installing (or after such a drop) compiles the kernels, which takes
minutes: :func:`compile_with_notice` says so on stderr before it starts and how long it took
when it is done; a process that finds the kernels cached prints nothing.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from collections.abc import Callable, Iterable

_STAMP = "kernel_sources.sha1"
ABOVE_KERNELS = ("harness", "wrappers", "__main__.py")
"""Top-level modules and folders of the package that no kernel depends on (not hashed): the
harness, the learners' adapters and the command line (``python -m quadformation_env``)."""


def refresh(package_dir: str) -> bool:
    """Delete stale cached kernels under ``package_dir``; True if anything was deleted."""
    sources, caches = [], []
    for root, dirs, files in os.walk(package_dir):
        top = root == package_dir
        dirs[:] = sorted(d for d in dirs if not (top and d in ABOVE_KERNELS))
        for name in sorted(files):
            if name.endswith(".py") and not (top and name in ABOVE_KERNELS):
                sources.append(os.path.join(root, name))
            elif name.endswith((".nbi", ".nbc")):
                caches.append(os.path.join(root, name))
    digest = hashlib.sha1()
    for path in sources:
        digest.update(os.path.relpath(path, package_dir).encode())
        with open(path, "rb") as f:
            digest.update(f.read())
    stamp_dir = os.path.join(package_dir, "__pycache__")
    stamp = os.path.join(stamp_dir, _STAMP)
    try:
        with open(stamp) as f:
            if f.read().strip() == digest.hexdigest():
                return False
    except OSError:
        pass
    try:
        for path in caches:
            os.remove(path)
        os.makedirs(stamp_dir, exist_ok=True)
        with open(stamp, "w") as f:
            f.write(digest.hexdigest())
    except OSError:  # read-only installation: nothing to refresh there
        return False
    return bool(caches)


COMPILE_NOTICE = ("quadformation_env: compiling the numba kernels once (about 45 s on 2 idle cores, longer on a "
                  "busy machine; cached afterwards) ...")
_noticed = False


def is_cached(kernels: Iterable) -> bool:
    """True when every numba dispatcher in ``kernels`` has a cache index that matches its source
    (numba then loads it instead of compiling); also True when that cannot be told (no cache, JIT off)."""
    try:
        return all(bool(k._cache._cache_file._load_index()) for k in kernels)
    except Exception:  # numba internals differ or the JIT is disabled: say nothing rather than guess
        return True


def compile_with_notice(kernels: Iterable, compile_all: Callable[[], object]) -> float | None:
    """Once per process: when ``kernels`` are not cached, print :data:`COMPILE_NOTICE` to stderr,
    run ``compile_all()`` (which must compile them) and print how long it took.

    Returns the seconds spent compiling, or None when the kernels were cached (nothing printed)
    or this process already checked.
    """
    global _noticed
    if _noticed:
        return None
    _noticed = True
    if is_cached(kernels):
        return None
    print(COMPILE_NOTICE, file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    compile_all()
    seconds = time.perf_counter() - t0
    print(f"quadformation_env: kernels compiled in {seconds:.0f} s", file=sys.stderr, flush=True)
    return seconds
