"""pybullet in this process: a silent first import, quiet stdout, and fast bound clients.

pybullet's C code writes straight to file descriptors 1 and 2 ("pybullet build time ..."
on import, "argv[0]=" on connect, V-HACD's log), past Python's `sys.stdout`, so every
caller that needs clean stdout / stderr (JSON on stdout, a CLI's one-line error on
stderr, a progress bar) goes through `import_pybullet` and `quiet_stdout`. `BoundClient`
is the physics client `SimWorld` steps, with pybullet's functions bound to it once.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import sys
from collections.abc import Iterator
from types import ModuleType
from typing import Any

__all__ = ["BoundClient", "import_pybullet", "quiet_stdout"]


class BoundClient:
    """pybullet's functions bound to one physics client, looked up once each.

    `pybullet_utils.bullet_client.BulletClient` builds a new partial (and runs
    `inspect.isbuiltin`) on every attribute access: ~1.7 us a call, and a grasp test
    makes ~1,250 calls. Here the first access caches the bound function on the instance.

    Args:
        pb: the pybullet module (`import_pybullet()`).

    Raises:
        RuntimeError: pybullet could not open a DIRECT client.
    """

    def __init__(self, pb: Any) -> None:
        self._pb = pb
        self._pid = os.getpid()
        self._client = pb.connect(pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("pybullet could not open a DIRECT physics client")

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._pb, name)
        if inspect.isbuiltin(attr):
            attr = functools.partial(attr, physicsClientId=self._client)
        self.__dict__[name] = attr
        return attr

    def __del__(self) -> None:
        # A forked child must not close its parent's client.
        if getattr(self, "_client", -1) >= 0 and self._pid == os.getpid():
            with contextlib.suppress(Exception):
                self._pb.disconnect(physicsClientId=self._client)
            self._client = -1


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Send C-level stdout to /dev/null for a while.

    pybullet's C code prints "pybullet build time ..." on import and "argv[0]=" on
    connect straight to file descriptor 1, which would corrupt JSON written to stdout
    (effgrasp-bench) and clutter the progress bar.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def import_pybullet() -> ModuleType:
    """The pybullet module, its first import with C-level stdout and stderr sent to /dev/null.

    Its C code prints "pybullet build time ..." on import, on stderr with this build
    (`quiet_stdout` silences stdout only), so a CLI whose contract is one line on stderr
    (`prog: error: ...`) would print two. Later imports are cached and silent.

    Returns:
        The imported `pybullet` module.
    """
    if "pybullet" not in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = {fd: os.dup(fd) for fd in (1, 2)}
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in saved:
                os.dup2(devnull, fd)
            import pybullet  # noqa: F401
        finally:
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            os.close(devnull)
    return sys.modules["pybullet"]
