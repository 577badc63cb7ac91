"""The controller registry: the mission layer's own kinds, the kinds packages above register,
and specs that a process which never imported those packages rebuilds."""

from __future__ import annotations

import pickle
import subprocess
import sys

import pytest

from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.mission.controllers import (
    CONTROLLERS,
    ControllerSpec,
    build_controller,
    register_controller,
    with_factory,
)
from ucmesl_cli.mission.runner import ScenarioSet, make_chunks


def test_the_mission_layer_registers_its_own_kinds():
    # (that it names no module above it, in code or strings, is tests/test_layers.py's)
    assert {"random", "skills", "still", "spin", "driver", "explorer"} <= set(CONTROLLERS)


def test_provider_packages_register_their_kinds_by_name():
    import ucmesl_cli.baselines  # noqa: F401
    import ucmesl_cli.selectors  # noqa: F401

    assert CONTROLLERS["frontier-pid"] == \
        "ucmesl_cli.baselines.frontier_pid:frontier_pid_controller"
    assert CONTROLLERS["ppo"] == CONTROLLERS["sac"] == "ucmesl_cli.baselines.rl:rl_controller"
    assert CONTROLLERS["rule"] == "ucmesl_cli.selectors.switching:rule_controller"
    assert CONTROLLERS["learned"] == "ucmesl_cli.selectors.learned:learned_controller"


def test_a_shipped_spec_carries_its_factory(smoke_cfg):
    import ucmesl_cli.baselines  # noqa: F401

    spec = with_factory(ControllerSpec("frontier-pid"))
    assert spec.factory == CONTROLLERS["frontier-pid"]
    assert with_factory(ControllerSpec("random")).factory == ""  # always registered
    assert with_factory(ControllerSpec("user")).factory == ""  # unknown: left as it is
    sc = ScenarioSet.for_level(smoke_cfg, "urban", "low", 3)
    chunks = make_chunks(smoke_cfg, sc, ControllerSpec("frontier-pid"), seed=0, stream=0,
                         chunk_size=2)
    assert [c.controller.factory for c in chunks] == [spec.factory] * 2


def test_a_fresh_process_rebuilds_a_spec_of_a_kind_it_never_registered(smoke_cfg, tmp_path):
    import ucmesl_cli.baselines  # noqa: F401

    path = tmp_path / "spec.pkl"
    path.write_bytes(pickle.dumps((with_factory(ControllerSpec("frontier-pid")), smoke_cfg)))
    code = (
        "import pickle, sys\n"
        "from ucmesl_cli.mission.controllers import build_controller\n"
        f"spec, cfg = pickle.loads(open({str(path)!r}, 'rb').read())\n"
        "assert 'ucmesl_cli.baselines' not in sys.modules\n"
        "print(type(build_controller(spec, cfg, 2)).__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "FrontierPID"


def test_unknown_kinds_and_bad_names_are_refused(smoke_cfg):
    with pytest.raises(UcmeslError, match="unknown controller 'nope'"):
        build_controller(ControllerSpec("nope"), smoke_cfg, 1)
    with pytest.raises(ValueError, match="module:name"):
        register_controller("bad", "no-colon")
    assert "bad" not in CONTROLLERS
