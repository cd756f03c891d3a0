"""Ahead-of-time build of the camera kernels (world/camera_kernels.py), so the world and `swarm sim`
render without numba in memory (~115 MiB of RSS and ~1.2 s of CPU at each start saved).

The same source as the JIT kernels, compiled by numba.pycc into world/__pycache__ (how: the build of
world/aot_kernels.py). An exported function checks none of its arguments, so ``load()`` returns the
kernels behind a check of each argument's dtype, dimensions and C layout against the one signature
declared here: a wrong argument is a TypeError naming it, never a wrong image.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

from world.aot_kernels import AotBuild, compile_module

_HERE = Path(__file__).resolve().parent

# kernel -> (its arguments, what it returns): "float64:2" = a C-contiguous 2-d float64 array,
# "float64" / "int64" = a scalar; as world/camera.py passes them (the JIT's one signature)
SIGNATURES = {
    "layout_kernel": (
        (
            *("float64:2", "float64:3", "float64:1", "float64:1", "float64", "float64"),
            *("float64:2", "float64:2", "float64:1", "bool:2", "bool:2", "int64"),
            *("float64:2", "float64:2", "float64:2", "float64:1", "int64:1", "float64:1"),
            *("float64:1", "float64:2", "float64:1", "float64:2", "int64"),
        ),
        (
            *("float64:2", "int64:2", "float64:2", "float64:3", "int64:3", "float64:3"),
            *("float64:3", "float64:4", "int8:3"),
        ),
    ),
    "shade_kernel": (
        (
            *("float64:2", "float64:3", "float64:1", "float64:1", "float64", "float64"),
            *("int8:3", "float64:2", "int64:2", "float64:2", "float64:2", "float64:3"),
            *("int64:3", "float64:3", "float64:3", "float64:3", "float64:1", "int64:1"),
            *("int64:1", "float64:1", "float64:2", "float64:1", "float64:2", "int64:1"),
            *("float64:3", "int64:1", "float64:2", "float64:3", "int64:1", "float64:2"),
            *("float64:2", "float64:2", "float64:3", "float64:3", "float64:1", "float64:1"),
            *("float64:1", "float64"),
        ),
        ("float32:4",),
    ),
    "sensor_kernel": (("float32:4", "float32:1", "float64:4"), ("uint8:4",)),
}
_NUMBA_DTYPE = {"bool": "boolean"}

BUILD = AotBuild(
    what="camera kernels",
    stem="_camera_kernels_aot",
    package_dir=_HERE,
    sources=tuple(
        _HERE / name
        for name in (
            "camera_kernels.py",
            "camera_aot.py",
            "aot_kernels.py",
            "geometry.py",  # constants the kernels take from these two
            "textures.py",
        )
    ),
    builder="world.camera_aot",
    instead="the numpy renderer (CameraRenderer kernel 'numpy') needs no build",
)


def numba_type(code: str) -> str:
    """'float64:2' -> 'float64[:, ::1]' (numba's C-contiguous array), 'int64' -> 'int64'."""
    dtype, _, ndim = code.partition(":")
    dtype = _NUMBA_DTYPE.get(dtype, dtype)
    if not ndim:
        return dtype
    return f"{dtype}[{', '.join([':'] * (int(ndim) - 1) + ['::1'])}]"


def numba_signature(kernel: str) -> str:
    arguments, returns = SIGNATURES[kernel]
    result = (
        numba_type(returns[0])
        if len(returns) == 1
        else (f"Tuple(({', '.join(numba_type(code) for code in returns)}))")
    )
    return f"{result}({', '.join(numba_type(code) for code in arguments)})"


def _expected(code: str) -> tuple[np.dtype, int]:
    """'float64:2' -> (float64, 2); a scalar has 0 dimensions."""
    dtype, _, ndim = code.partition(":")
    return np.dtype(dtype), int(ndim or 0)


def _passes(expected: tuple[np.dtype, int], value) -> bool:
    dtype, ndim = expected
    if ndim:
        return (
            isinstance(value, np.ndarray)
            and value.dtype == dtype
            and value.ndim == ndim
            and value.flags.c_contiguous
        )
    kinds = (int, np.integer) if dtype.kind == "i" else (int, float, np.integer, np.floating)
    return isinstance(value, kinds) and not isinstance(value, bool | np.bool_)


def _mismatch(kernel: str, index: int, expected: tuple[np.dtype, int], value) -> TypeError:
    dtype, ndim = expected
    if not ndim:
        wanted, got = str(dtype), type(value).__name__
    else:
        wanted = f"{dtype} {ndim}-d C-contiguous"
        got = (
            f"{value.dtype} {value.ndim}-d (C-contiguous: {value.flags.c_contiguous})"
            if isinstance(value, np.ndarray)
            else type(value).__name__
        )
    return TypeError(f"{kernel} argument {index}: expected {wanted}, got {got}")


def _checked(kernel: str, compiled):
    """``compiled`` behind the check of each argument against ``kernel``'s declared signature."""
    expected = [_expected(code) for code in SIGNATURES[kernel][0]]

    def call(*values):
        if len(values) != len(expected):
            raise TypeError(f"{kernel} takes {len(expected)} arguments, got {len(values)}")
        for index, (wanted, value) in enumerate(zip(expected, values)):
            if not _passes(wanted, value):
                raise _mismatch(kernel, index, wanted, value)
        return compiled(*values)

    return call


class CheckedKernels:
    """The compiled module's kernels (``layout_kernel``, ``shade_kernel``, ``sensor_kernel``), each
    call's arguments checked first."""

    def __init__(self, module) -> None:
        for kernel in SIGNATURES:
            setattr(self, kernel, _checked(kernel, getattr(module, kernel)))


@functools.cache
def _kernels_of(module) -> CheckedKernels:
    return CheckedKernels(module)


def load() -> CheckedKernels:
    """The compiled camera kernels (built on first use), behind their argument checks."""
    return _kernels_of(BUILD.load())


def _compile(name: str, out_dir: str) -> None:
    from world import camera_kernels  # lazy: numba, only in the build's child process

    compile_module(
        name,
        out_dir,
        {
            kernel: (getattr(camera_kernels, kernel).py_func, numba_signature(kernel))
            for kernel in SIGNATURES
        },
    )


if __name__ == "__main__":
    sys.exit(BUILD.builder_main(_compile, sys.argv))
