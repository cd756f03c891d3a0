"""Ahead-of-time build of the ray-cast kernel, so agent processes run it without numba in memory.

`import numba` and its JIT cache cost an agent process ~115 MiB of RSS (LLVM); the same kernel
source (agent/facade_kernels.py, unchanged, no fastmath) compiled once by numba.pycc into a plain
extension module costs ~1 MiB and needs only numpy at run time. `load()` returns that module,
building it first if needed: in a child process (`python -m agent.facade_aot`, so the caller never
maps LLVM), under a file lock (agents starting together build it once), into agent/__pycache__
under a name tagged with a hash of the kernel sources, numba's version and the platform (a stale
build is never loaded). A failed build is one clear error, never a silent switch of back-end.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import subprocess
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_SOURCES = ("facade_kernels.py", "facade_rules.py", "facade_index.py", "facade_aot.py")
# argument types of agent.facade_kernels.cast_rays, as agent.facade_index.GridFacadeIndex._cast
# passes them
CAST_RAYS_SIGNATURE = (
    "void(float64[::1], float64[::1], float64[::1], float64[::1], float64[:, ::1], int64[::1], "
    "float64[:, ::1], "
    "float64, float64, float64, int64, int64, int64[:, ::1], float64[:, ::1], boolean[::1], "
    "float64, int64, "
    "float64, int64, float64, int64[::1], boolean[::1], boolean[::1])"
)
_loaded = {}


def module_name() -> str:
    digest = hashlib.sha256()
    for name in _SOURCES:
        digest.update((_HERE / name).read_bytes())
    digest.update((_HERE.parent / "world" / "geometry.py").read_bytes())  # the hit rule's constants
    digest.update(_numba_version_record())
    digest.update(f"{sys.version_info[:2]} {platform.machine()}".encode())
    return f"_facade_kernels_aot_{digest.hexdigest()[:16]}"


def _numba_version_record() -> bytes:
    """numba's version file, found without importing numba or importlib.metadata (53 modules, ~2.7
    MiB of an agent's RSS for one version string, issue 9)."""
    spec = importlib.util.find_spec("numba")
    version_file = (
        Path(spec.origin).parent / "_version.py" if spec is not None and spec.origin else None
    )
    if version_file is None or not version_file.is_file():
        raise RuntimeError(
            "numba (its numba/_version.py) not found: the compiled ray-cast kernel cannot be "
            "built or checked; install numba or set ray_cast_backend = 'numpy'"
        )
    return version_file.read_bytes()


def module_path(name: str | None = None) -> Path:
    return (
        _HERE
        / "__pycache__"
        / f"{name or module_name()}{importlib.machinery.EXTENSION_SUFFIXES[0]}"
    )


def load():
    """The compiled module (has `cast_rays`), built on first use."""
    name = module_name()
    if name in _loaded:
        return _loaded[name]
    path = module_path(name)
    if not path.is_file():
        _build(name, path)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ImportError as error:
        raise RuntimeError(
            f"compiled ray-cast kernel {path} does not load ({error}); delete it to rebuild, "
            f"or set ray_cast_backend = 'numba' or 'numpy'"
        ) from None
    _loaded[name] = module
    return module


def _build(name: str, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building it right now
        if path.is_file():
            return
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(_HERE.parent), os.environ.get("PYTHONPATH", "")]),
        }
        done = subprocess.run(
            [sys.executable, "-m", "agent.facade_aot", name, str(path.parent)],
            capture_output=True,
            text=True,
            env=env,
        )
        if done.returncode != 0 or not path.is_file():
            tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
            raise RuntimeError(
                f"building the compiled ray-cast kernel {path} failed: {' | '.join(tail)}; "
                f"set ray_cast_backend = 'numba' or 'numpy'"
            )


def _compile(name: str, out_dir: str) -> None:
    from numba.pycc import CC

    from agent import facade_kernels  # lazy: numba, only in the build's child process

    cc = CC(name)
    cc.output_dir = out_dir
    cc.verbose = False
    cc.target_cpu = "host"  # built where it runs
    cc.export("cast_rays", CAST_RAYS_SIGNATURE)(facade_kernels.cast_rays.py_func)
    tmp_name = cc.output_file
    cc.output_file = f"{tmp_name}.{os.getpid()}.tmp"  # compile aside, then one atomic rename
    cc.compile()
    os.replace(Path(out_dir) / cc.output_file, Path(out_dir) / tmp_name)


if __name__ == "__main__":
    _compile(sys.argv[1], sys.argv[2])
