"""Ahead-of-time builds of numba kernels, so a process runs them without numba in memory.

`import numba` and its JIT cache cost a process ~115 MiB of RSS (LLVM) and ~1.2 s of CPU at start;
the same kernel source (unchanged, no fastmath) compiled once by numba.pycc into a plain extension
module costs ~1 MiB and needs only numpy at run time. ``AotBuild.load()`` returns that module,
building it first if needed: in a child process (``python -m BUILDER NAME OUT_DIR``, so the caller
never maps LLVM), under a file lock (processes starting together build it once), into the
package's __pycache__ under a name tagged with a hash of the kernel sources, numba's version and the
platform (a stale build is never loaded). A failed build is one clear error, never a silent switch
of back-end.

Users: the filter's ray cast (agent/facade_aot.py) and the world's camera (world/camera_aot.py).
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
from dataclasses import dataclass
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]  # the directory that holds agent/ and world/
_loaded: dict[str, object] = {}


@dataclass(frozen=True)
class AotBuild:
    """One compiled module: what it is (for messages), where it goes, what it is built from."""

    what: str  # "ray-cast kernel", "camera kernels"
    stem: str  # the module name's prefix, e.g. "_facade_kernels_aot"
    package_dir: Path  # its build goes to package_dir/__pycache__
    sources: tuple[Path, ...]  # every file whose change needs a new build
    builder: str  # the module run as `python -m builder NAME OUT_DIR` to build it
    instead: str  # what the user can set instead, e.g. "set ray_cast_backend = 'numpy'"

    def module_name(self) -> str:
        digest = hashlib.sha256()
        for path in self.sources:
            digest.update(path.read_bytes())
        digest.update(self._numba_version_record())
        digest.update(f"{sys.version_info[:2]} {platform.machine()}".encode())
        return f"{self.stem}_{digest.hexdigest()[:16]}"

    def module_path(self, name: str | None = None) -> Path:
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        return self.package_dir / "__pycache__" / f"{name or self.module_name()}{suffix}"

    def load(self):
        """The compiled module, built on first use."""
        name = self.module_name()
        if name in _loaded:
            return _loaded[name]
        path = self.module_path(name)
        if not path.is_file():
            self._build(name, path)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except ImportError as error:
            raise RuntimeError(
                f"compiled {self.what} {path} does not load ({error}); delete it to rebuild, "
                f"or {self.instead}"
            ) from None
        _loaded[name] = module
        return module

    def _build(self, name: str, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building it right now
            if path.is_file():
                return
            env = {
                **os.environ,
                "PYTHONPATH": os.pathsep.join([str(_ROOT), os.environ.get("PYTHONPATH", "")]),
            }
            done = subprocess.run(
                [sys.executable, "-m", self.builder, name, str(path.parent)],
                capture_output=True,
                text=True,
                env=env,
            )
            if done.returncode != 0 or not path.is_file():
                tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
                raise RuntimeError(
                    f"building the compiled {self.what} {path} failed: {' | '.join(tail)}; "
                    f"{self.instead}"
                )

    def builder_main(self, compile_, argv: list[str]) -> int:
        """The builder's command line, ``python -m BUILDER NAME OUT_DIR`` (``load`` runs it): a
        wrong call is one usage line and exit code 2."""
        if len(argv) != 3 or not Path(argv[2]).is_dir():
            print(
                f"usage: python -m {self.builder} NAME OUT_DIR (an existing directory; the "
                f"first use of the {self.what} runs this)",
                file=sys.stderr,
            )
            return 2
        compile_(argv[1], argv[2])
        return 0

    def _numba_version_record(self) -> bytes:
        """numba's version file, found without importing numba or importlib.metadata (53
        modules, ~2.7 MiB of an agent's RSS for one version string, issue 9)."""
        spec = importlib.util.find_spec("numba")
        version_file = (
            Path(spec.origin).parent / "_version.py" if spec is not None and spec.origin else None
        )
        if version_file is None or not version_file.is_file():
            raise RuntimeError(
                f"numba (its numba/_version.py) not found: the compiled {self.what} cannot be "
                f"built or checked; install numba or {self.instead}"
            )
        return version_file.read_bytes()


def compile_module(name: str, out_dir: str, exports: dict[str, tuple[object, str]]) -> None:
    """Build module ``name`` in ``out_dir`` with ``exports``: exported name -> (the kernel's
    python function, its one numba signature). Called in the builder's child process only."""
    from numba.pycc import CC  # lazy: numba, only in the build's child process

    cc = CC(name)
    cc.output_dir = out_dir
    cc.verbose = False
    cc.target_cpu = "host"  # built where it runs, as the JIT would
    for export, (function, signature) in exports.items():
        cc.export(export, signature)(function)
    final = cc.output_file
    cc.output_file = f"{final}.{os.getpid()}.tmp"  # compile aside, then one atomic rename
    cc.compile()
    os.replace(Path(out_dir) / cc.output_file, Path(out_dir) / final)
