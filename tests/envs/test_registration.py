"""How gymnasium finds the environments: importing ucmesl_cli.envs registers both ids, and an
id that names the module (``ucmesl_cli.envs:ucmesl/RescueNav-v0``) imports it on its own.
gymnasium 1.x loads no plugin entry points, so a bare id in a fresh process is unknown."""

from __future__ import annotations

import json
import subprocess
import sys

IDS = ("ucmesl/RescueNav-v0", "ucmesl/SkillSelect-v0")

PROBE = """
import json, sys
from gymnasium.envs.registration import _find_spec  # how gymnasium.make looks an id up
out = {}
for env_id in sys.argv[1:]:
    try:
        spec = _find_spec(env_id)
        out[env_id] = spec.entry_point
    except Exception as exc:
        out[env_id] = type(exc).__name__
out["heavy"] = sorted(m for m in ("torch", "stable_baselines3", "numba") if m in sys.modules)
print(json.dumps(out))
"""


def _fresh(*ids: str) -> dict[str, object]:
    proc = subprocess.run([sys.executable, "-c", PROBE, *ids], capture_output=True,
                          text=True, check=True, timeout=300)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_module_qualified_ids_register_in_a_fresh_process_without_loading_the_stack():
    out = _fresh(*(f"ucmesl_cli.envs:{i}" for i in IDS), "ucmesl/RescueNav-v0")
    assert out["ucmesl_cli.envs:ucmesl/RescueNav-v0"] == "ucmesl_cli.baselines.rescue_nav:RescueNav"
    assert out["ucmesl_cli.envs:ucmesl/SkillSelect-v0"] == (
        "ucmesl_cli.selectors.skill_select:SkillSelect")
    # after the first import the bare id is known too
    assert out["ucmesl/RescueNav-v0"] == "ucmesl_cli.baselines.rescue_nav:RescueNav"
    assert out["heavy"] == []


def test_a_bare_id_needs_the_import_first():
    out = _fresh("ucmesl/RescueNav-v0")
    assert out["ucmesl/RescueNav-v0"] != "ucmesl_cli.baselines.rescue_nav:RescueNav"
