"""Ahead-of-time build of the filter's kernels, so agent processes run them without numba in memory.

The kernel sources (the ray cast of agent/facade_kernels.py, KLD-sampling's sizing of
agent/resampling_kernels.py; unchanged, no fastmath) compiled once by numba.pycc into a plain
extension module in agent/__pycache__; how it is built, named and loaded (in a child process, under
a file lock, a stale build never loaded): world/aot_kernels.py. ``load()`` returns the module (it
has ``cast_rays`` and ``kld_prefix_size``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from world.aot_kernels import AotBuild, compile_module

_HERE = Path(__file__).resolve().parent
# argument types of agent.facade_kernels.cast_rays, as agent.facade_index.GridFacadeIndex._cast
# passes them
CAST_RAYS_SIGNATURE = (
    "void(float64[::1], float64[::1], float64[::1], float64[::1], float64[:, ::1], int64[::1], "
    "float64[:, ::1], "
    "float64, float64, float64, int64, int64, int64[:, ::1], float64[:, ::1], boolean[::1], "
    "float64, int64, "
    "float64, int64, float64, int64[::1], boolean[::1], boolean[::1])"
)
# agent.resampling_kernels.kld_prefix_size, as agent.resampling.KLDResampler passes them
KLD_PREFIX_SIZE_SIGNATURE = (
    "int64(float64[:, ::1], int64[::1], float64[::1], float64[::1], int64, int64)"
)
BUILD = AotBuild(
    what="filter kernels (ray cast, KLD sizing)",
    stem="_facade_kernels_aot",
    package_dir=_HERE,
    sources=(
        *(
            _HERE / name
            for name in (
                "facade_kernels.py",
                "facade_rules.py",
                "facade_index.py",
                "facade_aot.py",
                "resampling_kernels.py",
            )
        ),
        _HERE.parent / "world" / "geometry.py",  # the hit rule's constants
        _HERE.parent / "world" / "aot_kernels.py",  # how it is compiled
    ),
    builder="agent.facade_aot",
    instead="set [agent.filter.ray_cast] backend = 'numba' or 'numpy'",
)
load = BUILD.load


def _compile(name: str, out_dir: str) -> None:
    from agent import facade_kernels, resampling_kernels  # lazy: numba, the build's child only

    compile_module(
        name,
        out_dir,
        {
            "cast_rays": (facade_kernels.cast_rays.py_func, CAST_RAYS_SIGNATURE),
            "kld_prefix_size": (
                resampling_kernels.kld_prefix_size.py_func,
                KLD_PREFIX_SIZE_SIGNATURE,
            ),
        },
    )


if __name__ == "__main__":
    sys.exit(BUILD.builder_main(_compile, sys.argv))
