"""The BLAS kernels are pinned before numpy loads: by the ``ucmesl`` command, in a fresh
interpreter, and in the worker processes it starts; a user's own choice is kept."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap

import pytest

from ucmesl_cli.machine import BLAS_CORE, _cpu_flags, pin_kernels

AVX2 = platform.machine().lower() in ("x86_64", "amd64") and {"avx2", "fma"} <= _cpu_flags()
needs_avx2 = pytest.mark.skipif(not AVX2, reason="the pin applies to x86-64 CPUs with AVX2")

REPORT = textwrap.dedent("""
    import json, os, sys
    from threadpoolctl import threadpool_info

    def blas_cores(_=None):
        import numpy, scipy.linalg  # noqa: F401 - both bring their OpenBLAS
        return sorted({i.get("architecture") for i in threadpool_info()
                       if i.get("internal_api") == "openblas"})
""")


def _run(code: str, tmp_path, env: dict[str, str] | None = None) -> str:
    script = tmp_path / "probe.py"
    script.write_text(REPORT + textwrap.dedent(code))
    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          env={**base, **(env or {})}, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@needs_avx2
def test_a_fresh_interpreter_and_its_workers_run_the_pinned_kernels(tmp_path):
    out = _run("""
        from ucmesl_cli.machine import pin_kernels
        from ucmesl_cli.parallel.executors import ProcessExecutor
        if __name__ == "__main__":
            print(json.dumps(pin_kernels()))
            print(json.dumps(blas_cores()))
            with ProcessExecutor(2) as ex:
                print(json.dumps(ex.map(blas_cores, [0, 1])))
    """, tmp_path)
    set_, here, workers = (json.loads(line) for line in out.splitlines())
    assert set_ == {"OPENBLAS_CORETYPE": BLAS_CORE}
    assert here == [BLAS_CORE] and workers == [[BLAS_CORE], [BLAS_CORE]]


@needs_avx2
def test_a_core_the_user_chose_is_kept(tmp_path):
    out = _run("""
        from ucmesl_cli.machine import pin_kernels
        print(json.dumps(pin_kernels()))
        print(json.dumps(blas_cores()))
    """, tmp_path, env={"OPENBLAS_CORETYPE": "Sandybridge"})
    assert [json.loads(line) for line in out.splitlines()] == [{}, ["Sandybridge"]]


def test_the_command_pins_before_it_runs(tmp_path):
    out = _run("""
        from ucmesl_cli.cli import main as m
        m.main = lambda: print(os.environ.get("OPENBLAS_CORETYPE"), "numpy" in sys.modules) or 0
        m.entry()
    """, tmp_path)
    assert out == (f"{BLAS_CORE} False" if AVX2 else "None False")


def test_nothing_is_set_once_numpy_is_loaded_or_without_avx2(monkeypatch):
    import numpy  # noqa: F401

    monkeypatch.delenv("OPENBLAS_CORETYPE", raising=False)
    assert pin_kernels({"avx2", "fma"}) == {} and "OPENBLAS_CORETYPE" not in os.environ
    monkeypatch.delitem(sys.modules, "numpy")
    assert pin_kernels({"avx", "sse4_2"}) == {} and "OPENBLAS_CORETYPE" not in os.environ


def test_cpu_flags_are_read_from_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma\nbugs\t\t: none\n\n"
                    "processor\t: 1\nflags\t\t: fpu sse2\n")  # the first processor counts
    assert _cpu_flags(str(info)) == {"fpu", "sse2", "avx", "avx2", "fma"}
    assert _cpu_flags(str(tmp_path / "absent")) == set()


def test_ray_workers_are_started_with_the_pinned_kernels(monkeypatch):
    """A Ray worker on another node does not inherit this process's environment: the
    runtime environment carries the pin (and a local instance's workers get it too)."""
    import ray

    from ucmesl_cli.parallel.executors import RayExecutor

    seen = {}
    monkeypatch.setenv("OPENBLAS_CORETYPE", BLAS_CORE)  # as pin_kernels leaves it
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kw: seen.update(kw))
    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 4})
    RayExecutor(workers=1, address="head:6379")
    assert seen["runtime_env"]["env_vars"] == {"NUMBA_NUM_THREADS": "1",
                                               "OPENBLAS_CORETYPE": BLAS_CORE}


def test_quiet_threads_asks_for_passive_waiting_and_keeps_a_users_choice(monkeypatch):
    from ucmesl_cli.machine import WAIT_POLICY, quiet_threads

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    assert quiet_threads() == {"OMP_WAIT_POLICY": WAIT_POLICY} == {"OMP_WAIT_POLICY": "PASSIVE"}
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    assert quiet_threads() == {} and os.environ["OMP_WAIT_POLICY"] == "ACTIVE"


def test_the_command_sets_the_wait_policy_before_its_command_runs(tmp_path):
    code = """
        import os, sys
        import ucmesl_cli.cli.main as m
        m.main = lambda: print(os.environ.get("OMP_WAIT_POLICY")) or 0
        m.entry()
    """
    base = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    for env, want in (({}, "PASSIVE"), ({"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE")):
        done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                              text=True, env={**base, **env}, timeout=300)
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == want
