"""The same BLAS kernels on every x86-64 machine with AVX2 and FMA (ours).

OpenBLAS, the BLAS of numpy and scipy, picks its kernels by the CPU it loads on: Haswell
kernels on an AVX2 machine (AMD's Zen included), others (SkylakeX) on an Intel AVX-512 one.
The kernels round differently, and the SLAM's 3 x 3 algebra, the world geometry and the
kriging of the hazard map go through them, so the same seed would give different bits on
machines of different kinds (``docs/deviations.md``, "Machines of different kinds").
:func:`pin_kernels` asks OpenBLAS for its Haswell kernels wherever they run, before numpy
loads it. Worker processes inherit the setting with the rest of the environment, and Ray
workers get it in their runtime environment.
"""

from __future__ import annotations

import os
import platform
import sys

BLAS_CORE = "Haswell"
"""The OpenBLAS core asked for: its kernels need AVX2 and FMA (most x86-64 CPUs made since
2015 have both), and are the ones OpenBLAS picks by itself on an AVX2 machine."""
PINNED = ("OPENBLAS_CORETYPE",)
"""The environment variables :func:`pin_kernels` sets, and which workers carry on (they run
numba on one thread, so :func:`quiet_threads` does not concern them)."""


def _cpuinfo(path: str = "/proc/cpuinfo") -> dict[str, str]:
    """The first processor's fields as Linux lists them (empty where it does not)."""
    fields: dict[str, str] = {}
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            for line in f:
                if not line.strip():
                    break  # the end of the first processor's block
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return fields


def _cpu_flags(path: str = "/proc/cpuinfo") -> set[str]:
    """The CPU's feature flags as Linux lists them (empty where it does not)."""
    return set(_cpuinfo(path).get("flags", "").split())


def pin_kernels(flags: set[str] | None = None) -> dict[str, str]:
    """Ask OpenBLAS for its Haswell kernels, unless the user chose a core, numpy is loaded
    already (then it is too late), or this is not an x86-64 CPU with AVX2 and FMA.

    Returns what was set (empty when nothing was)."""
    if "OPENBLAS_CORETYPE" in os.environ or "numpy" in sys.modules:
        return {}
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return {}
    if not {"avx2", "fma"} <= (_cpu_flags() if flags is None else flags):
        return {}
    os.environ["OPENBLAS_CORETYPE"] = BLAS_CORE
    return {"OPENBLAS_CORETYPE": BLAS_CORE}


WAIT_POLICY = "PASSIVE"
"""What :func:`quiet_threads` asks OpenMP for while a thread waits for work."""


def quiet_threads() -> dict[str, str]:
    """Let numba's OpenMP threads sleep rather than spin while they wait for work, unless the
    user chose a policy.

    The compiled kernels run their ``prange`` loops on numba's OpenMP layer (GNU libgomp),
    whose threads spin at the end of each parallel loop before they sleep. On a machine
    shared with other jobs a spinning thread takes the core its sibling needs to finish the
    loop: one process on 2 threads beside two other jobs ran 2.7 k robot-steps/s, 6.2 k on 1
    thread and 8.0 k on 2 passive threads (``docs/performance.md``, "Threads on a shared
    machine"). libgomp reads the variable when it loads, at the first parallel loop, so this
    must run before any kernel does; results do not depend on it. Returns what was set."""
    if "OMP_WAIT_POLICY" in os.environ:
        return {}
    os.environ["OMP_WAIT_POLICY"] = WAIT_POLICY
    return {"OMP_WAIT_POLICY": WAIT_POLICY}


def pinned_environment() -> dict[str, str]:
    """The pinned variables as this process has them, for workers started elsewhere."""
    return {k: os.environ[k] for k in PINNED if k in os.environ}


LIBRARIES = ("numpy", "scipy", "numba", "llvmlite", "gtsam", "pymunk", "ribs", "h5py",
             "pykrige", "torch", "stable-baselines3", "sb3-contrib")
"""The libraries whose versions a file's ``machine`` attribute records: the ones its
numbers are computed with."""


def machine_info() -> dict[str, object]:
    """What the bits of a result depend on beyond the seed and the config: the CPU, the
    kernels OpenBLAS runs in this process and the libraries' versions (every file's
    ``machine`` attribute; ``docs/archive-format.md``)."""
    from importlib.metadata import PackageNotFoundError, version

    from threadpoolctl import threadpool_info  # installed with pyribs

    libraries = {}
    for name in LIBRARIES:
        try:
            libraries[name] = version(name)
        except PackageNotFoundError:
            pass
    blas = sorted({f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}"
                   for i in threadpool_info() if i.get("user_api") == "blas"})
    cpu = _cpuinfo()
    flags = set(cpu.get("flags", "").split())
    return {"cpu": cpu.get("model name") or platform.processor() or platform.machine(),
            "machine": platform.machine(),
            "simd": [f for f in ("avx", "avx2", "fma", "avx512f") if f in flags],
            "blas": blas, "libraries": libraries}
